"""The store's durability contract on real storage: every acknowledging call fsyncs before it
returns (seen with strace), and acknowledged jobs survive a file system forced read-only."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]

# Submits, completes a task and cancels a job, marking each call with an access() of a path
# that strace shows, so the syncs can be placed between the marks.
_MARKED = """
import os, sys
from services.dispatcher.store import Store

def mark(name):
    os.access("/vantage-mark/" + name, os.F_OK)

store = Store(sys.argv[1])
base = {"request": store.put_blob(b"request"), "mesh": store.put_blob(b"mesh")}
mark("submit-begin")
job, _, _ = store.submit(None, "part", base, now_ns=0)
mark("submit-end")
task = store.lease(("sample",), "w", 10**9, now_ns=1)
sha = store.put_blob(b"sample")
mark("complete-begin")
assert store.complete(task.lease_id, task.id, {"sample": sha}, {"method": "paper"}, now_ns=2).ok
mark("complete-end")
mark("cancel-begin")
assert store.cancel(job, now_ns=3).ok
mark("cancel-end")
"""


def _syncs_between_marks(trace: str) -> dict[str, int]:
    """For each marked call, how many fsync/fdatasync calls happened inside it."""
    counts: dict[str, int] = {}
    inside: str | None = None
    for line in trace.splitlines():
        if "/vantage-mark/" in line:
            name = line.split("/vantage-mark/")[1].split('"')[0]
            call, edge = name.rsplit("-", 1)
            inside = call if edge == "begin" else None
            counts.setdefault(call, 0)
        elif inside is not None and ("fsync(" in line or "fdatasync(" in line):
            counts[inside] += 1
    return counts


@pytest.mark.skipif(shutil.which("strace") is None, reason="strace is not installed")
def test_submit_complete_and_cancel_sync_before_they_return(tmp_path: Path) -> None:
    script = tmp_path / "marked.py"
    script.write_text(_MARKED)
    trace = tmp_path / "trace"
    calls = "trace=fsync,fdatasync,access,faccessat,faccessat2"
    argv = ["strace", "-f", "-o", str(trace), "-e", calls]
    done = subprocess.run(
        [*argv, sys.executable, str(script), str(tmp_path / "queue")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    cannot = ("ptrace", "invalid system call")  # no tracing here, or an older strace
    if done.returncode != 0 and any(why in done.stderr for why in cannot):
        pytest.skip(f"strace cannot trace here: {done.stderr.strip()}")
    assert done.returncode == 0, done.stderr
    counts = _syncs_between_marks(trace.read_text())
    assert set(counts) == {"submit", "complete", "cancel"}
    assert all(n >= 1 for n in counts.values()), counts


# Submits jobs, completes the first task of some and cancels one, then prints what was
# acknowledged (each job's state and task counts) and waits to be killed.
_ACKS = """
import json, sys, time
from services.dispatcher.store import Store

store = Store(sys.argv[1])
jobs = []
for i in range(8):
    base = {"request": store.put_blob(b"request %d" % i), "mesh": store.put_blob(b"mesh" * 500)}
    jobs.append(store.submit(None, "part", base, now_ns=i)[0])
for job in jobs[:3]:
    task = store.lease(("sample",), "w", 10**12, now_ns=10)
    sha = store.put_blob(b"sample of " + job.encode())
    assert store.complete(task.lease_id, task.id, {"sample": sha}, {"method": "paper"}, 11).ok
assert store.cancel(jobs[-1], now_ns=12).ok
acked = {j: [store.job(j)["state"], store.task_counts(j)] for j in jobs}
print(json.dumps(acked), flush=True)
time.sleep(600)
"""


def _sh(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=60)


def _loop_device(image: Path) -> str:
    """A loop device over ``image`` with a fresh ext4, or skip saying why there is none."""
    if os.geteuid() != 0:
        pytest.skip("needs root for losetup and mount")
    for tool in ("losetup", "mkfs.ext4", "fsck.ext4", "mount", "umount"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed")
    with image.open("wb") as f:
        f.truncate(64 * 2**20)
    made = _sh("losetup", "--find", "--show", str(image))
    if made.returncode != 0:
        pytest.skip(f"no loop device: {made.stderr.strip()}")
    dev = made.stdout.strip()
    if _sh("mkfs.ext4", "-q", dev).returncode != 0:
        _sh("losetup", "-d", dev)
        pytest.skip(f"mkfs.ext4 failed on {dev}")
    return dev


def _acknowledge_then_crash(dev: str, mnt: Path) -> dict[str, list[object]]:
    """Run `_ACKS` on the mounted file system and force it read-only (the journal aborted, as
    an OS crash leaves it) right after the acks; returns what was acknowledged."""
    child = subprocess.Popen(
        [sys.executable, "-c", _ACKS, str(mnt / "queue")],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        acked = json.loads(child.stdout.readline())
        trigger = Path("/sys/fs/ext4") / Path(dev).name / "trigger_fs_error"
        if not trigger.exists():
            pytest.skip(f"{trigger} is missing: this kernel cannot force an ext4 error")
        trigger.write_text("1\n")
    finally:
        child.kill()
        child.wait()
    return dict(acked)


@pytest.mark.slow
def test_acknowledged_jobs_survive_a_file_system_forced_read_only(tmp_path: Path) -> None:
    from services.dispatcher.store import Store

    dev = _loop_device(tmp_path / "disk.img")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    try:
        assert _sh("mount", "-o", "errors=remount-ro", dev, str(mnt)).returncode == 0
        acked = _acknowledge_then_crash(dev, mnt)
        assert _sh("umount", str(mnt)).returncode == 0
        fsck = _sh("fsck.ext4", "-fy", dev)
        assert fsck.returncode in (0, 1), fsck.stdout  # 1: errors corrected
        assert _sh("mount", dev, str(mnt)).returncode == 0
        store = Store(mnt / "queue")
        found = {j: [store.job(j)["state"], store.task_counts(j)] for j in acked if store.job(j)}
        store.close()
        assert found == acked
        assert sorted(state for state, _ in acked.values()).count("cancelled") == 1
    finally:
        _sh("umount", str(mnt))
        _sh("losetup", "-d", dev)
