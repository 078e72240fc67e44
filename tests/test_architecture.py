"""The import contracts in pyproject.toml hold, and they would catch the imports they forbid.

Each check runs ``lint-imports`` once on a tree (one import graph for all its contracts).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "core", "services", "vantage")
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    """Check the contracts of ``root/pyproject.toml`` against the packages under ``root``."""
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache", "--no-logo", "pyproject.toml"],
        cwd=root,
        capture_output=True,
        text=True,
        check=False,
    )


def _copy_project(target: Path) -> None:
    """Copy the four packages' modules and pyproject.toml (the contracts) to ``target``."""
    for package in PACKAGES:
        for module in (ROOT / package).rglob("*.py"):
            copy = target / module.relative_to(ROOT)
            copy.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(module, copy)
    shutil.copyfile(ROOT / "pyproject.toml", target / "pyproject.toml")


def test_the_import_contracts_are_kept() -> None:
    result = _lint_imports(ROOT)
    assert result.returncode == 0, f"lint-imports:\n{result.stdout}{result.stderr}"


@pytest.mark.parametrize(
    ("module", "imported", "reported"),
    [
        pytest.param(
            "services/segmenter/worker.py",
            "vantage.cli",
            r"services\.segmenter\.worker -> vantage\.cli",
            id="service-imports-the-cli",
        ),
        pytest.param(
            "services/robot_bridge/run.py",
            "vantage.commands",
            r"services\.robot_bridge\.run -> vantage\.commands",
            id="service-imports-the-commands",
        ),
        pytest.param(
            "common/audit.py",
            "core.scene",
            r"common\.audit -> core\.scene",
            id="common-imports-the-library",
        ),
        pytest.param(
            "core/pipeline/run.py",
            "services.dispatcher.dag",
            r"core\.pipeline\.run -> services\.dispatcher\.dag",
            id="library-imports-a-service",
        ),
        pytest.param("core/parts.py", "zenoh", r"core\.parts -> zenoh", id="library-imports-zenoh"),
        pytest.param(
            "core/robot/motion.py",
            "core.robot.ordering",
            # the report names one edge of the cycle to remove, either one
            r"- \.(motion -> \.ordering|ordering -> \.motion) ",
            id="cycle-between-siblings",
        ),
    ],
)
def test_the_contracts_catch_a_forbidden_import(
    tmp_path: Path, module: str, imported: str, reported: str
) -> None:
    _copy_project(tmp_path)
    with (tmp_path / module).open("a") as source:
        source.write(f"\nimport {imported}\n")
    result = _lint_imports(tmp_path)
    report = result.stdout + result.stderr
    assert result.returncode != 0, f"lint-imports kept every contract:\n{report}"
    assert re.search(reported, report), f"lint-imports does not name {reported!r}:\n{report}"
