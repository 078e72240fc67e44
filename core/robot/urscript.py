"""An executed plan as a program for a real UR5e: URScript, joint-target CSV and camera-pose CSV.

:func:`urscript` writes the moves of an :class:`~common.execution.ExecutionReport` the way the
robot bridge drove them (:mod:`services.robot_bridge.execution`): the arm goes home first;
before a setup change or a turn of the table it parks at home (the moves the collision check
tested start there); then a ``movej`` to each stop, at rest (blend radius 0), and a capture.
What the cell does besides moving the arm is a call of a hook defined at the top of the
script, to adapt to the real cell:

* ``vantage_setup(name)``: the part must be placed as setup ``name`` says (``"upright"``: as
  planned; ``"flipped"``: turned over onto its top face). Default: a blocking popup for the
  operator. Called before the first step too, since the script cannot know how the part sits.
* ``vantage_turntable(angle_rad)``: turn the table to ``angle_rad`` (rad, about the fixture's
  z axis). Default: target to output float register 0, a pulse on standard digital output 1,
  then a wait for standard digital input 1 (in position). Called before the first step too.
* ``vantage_capture(step)``: take the image of a step. Default: wait for the arm to settle,
  then a trigger pulse on standard digital output 0.

The text is deterministic (no time stamps; floats as their shortest round-trip form), and
:func:`read_urscript` reads our own scripts back. Units: radians, metres, seconds.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
from numpy.typing import ArrayLike

from common.errors import VantageError
from common.execution import ExecutionReport, StepReport
from common.version import __version__
from core.robot.cell import HOME_Q, Cell
from core.robot.ik import JointLimits
from core.robot.kinematics import forward
from core.robot.motion import A_MAX, CAPTURE_S, SETTLE_S, V_MAX

__all__ = [
    "MAGIC",
    "ReadStep",
    "URScriptError",
    "camera_poses_csv",
    "joint_targets_csv",
    "read_urscript",
    "urscript",
]

#: The first line of every script :func:`urscript` writes; :func:`read_urscript` requires it.
MAGIC: Final = "# Vantage URScript program v1"
_MAIN: Final = "vantage_inspection"
#: Turntable angles closer than this (rad) are the same stop, as the bridge takes them.
_SAME_ANGLE_RAD: Final = 1e-9
#: Setup names the script can quote as they are.
_NAME = re.compile(r"[A-Za-z0-9_.\- ]{1,64}")
_NUM = r"(-?\d+(?:\.\d+)?)"
_MOVEJ = re.compile(rf"  movej\(\[{_NUM}{f', {_NUM}' * 5}\], a={_NUM}, v={_NUM}, r=0\)")
_SETUP = re.compile(r'  vantage_setup\("([A-Za-z0-9_.\- ]{1,64})"\)')
_TURN = re.compile(rf"  vantage_turntable\({_NUM}\)")
_CAPTURE = re.compile(r"  vantage_capture\((\d+)\)")


class URScriptError(VantageError):
    """Raised when a report cannot be written as URScript, or a text is not a Vantage script."""


@dataclass(frozen=True)
class ReadStep:
    """One statement of a script's main function, as :func:`read_urscript` reads it back.

    Attributes
    ----------
    kind : {"movej", "setup", "turntable", "capture"}
    q : tuple of 6 float
        movej target (rad); empty otherwise.
    a, v : float
        movej joint acceleration (rad/s²) and speed (rad/s); NaN otherwise.
    setup : str
        The setup hook's name; ``""`` otherwise.
    angle_rad : float
        The turntable hook's target (rad); NaN otherwise.
    step : int
        The capture hook's step; -1 otherwise.
    """

    kind: Literal["movej", "setup", "turntable", "capture"]
    q: tuple[float, ...] = ()
    a: float = math.nan
    v: float = math.nan
    setup: str = ""
    angle_rad: float = math.nan
    step: int = -1


def urscript(
    report: ExecutionReport,
    *,
    part: str | None = None,
    joint_speed: float = V_MAX,
    joint_acceleration: float = A_MAX,
    settle_s: float = SETTLE_S,
    trigger_s: float = CAPTURE_S,
    joint_limits: JointLimits | None = None,
) -> str:
    """The URScript program that drives ``report``'s steps as the bridge drove them.

    Args:
        report: an executed plan; its steps in order.
        part: the part's name for the header (the report names only the plan's hash).
        joint_speed: of every movej (rad/s); at most the UR5e's limit, π rad/s. Default the
            executor's and the cycle-time estimate's (:data:`~core.robot.motion.V_MAX`).
        joint_acceleration: of every movej (rad/s²). Default :data:`~core.robot.motion.A_MAX`.
        settle_s: wait at each stop before the trigger (s), for vibration to die down.
        trigger_s: how long the trigger output stays high (s), the exposure.
        joint_limits: every target must lie within them; default the UR5e's.

    Raises:
        URScriptError: a limit out of range, a target outside the joint limits or not finite,
            a setup name that cannot be quoted, or a report without steps.
    """
    _check_settings(joint_speed, joint_acceleration, settle_s, trigger_s)
    _check_steps(report.steps, joint_limits or JointLimits.ur5e())
    lines = [
        *_header(report, part, joint_speed, joint_acceleration),
        *_hooks(settle_s, trigger_s),
        f"def {_MAIN}():",
        *_body(report, joint_speed, joint_acceleration),
        "end",
        "",
        f"{_MAIN}()",
    ]
    return "\n".join(lines) + "\n"


def _check_settings(speed: float, acceleration: float, settle_s: float, trigger_s: float) -> None:
    """Refuse a joint speed beyond the UR5e's limit and non-positive or infinite values."""
    if not (math.isfinite(speed) and 0 < speed <= V_MAX):
        raise URScriptError(
            f"joint speed {speed} rad/s is outside (0, {V_MAX:.4f}]: the UR5e's joints turn at "
            "most 180°/s; UR's movej default is 1.05 rad/s"
        )
    if not (math.isfinite(acceleration) and acceleration > 0):
        raise URScriptError(
            f"joint acceleration {acceleration} rad/s² must be positive and finite; UR's movej "
            f"default is 1.4 rad/s², the planning value {A_MAX} rad/s²"
        )
    for name, value in (("settle", settle_s), ("trigger", trigger_s)):
        if not (math.isfinite(value) and value >= 0):
            raise URScriptError(f"{name} time {value} s must be a non-negative number of seconds")


def _check_steps(steps: Sequence[StepReport], limits: JointLimits) -> None:
    """Refuse what the controller would refuse or the script cannot quote."""
    if not steps:
        raise URScriptError("the report has no steps: there is nothing to drive")
    for s in steps:
        q = np.asarray(s.q, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)) or not math.isfinite(s.turntable_rad):
            raise URScriptError(f"step {s.step}: joints {s.q} are not six finite angles (rad)")
        if not limits.contains(q):
            raise URScriptError(
                f"step {s.step}: joints {s.q} lie outside the joint limits; the controller "
                "would refuse the move: execute the plan again"
            )
        if not _NAME.fullmatch(s.setup):
            raise URScriptError(
                f"step {s.step}: setup name {s.setup!r} cannot be quoted in URScript: use "
                "letters, digits, spaces, '_', '.' or '-' (at most 64)"
            )


def _header(report: ExecutionReport, part: str | None, speed: float, acc: float) -> list[str]:
    """The comment block: what the program is, where it comes from, its units and settings."""
    if part is not None and ("\n" in part or "\r" in part):
        raise URScriptError(f"part name {part!r} must be one line")
    named = part if part is not None else "not given (the plan's hash is below)"
    return [
        MAGIC,
        f"# job: {report.job_id}",
        f"# part: {named}",
        f"# plan sha256: {report.plan_sha256}",
        f"# generated by vantage {__version__} from the job's execution report",
        "# units: joint angles rad, lengths m, times s; speeds rad/s, accelerations rad/s^2",
        f"# steps: {len(report.steps)}, visiting order: {report.settings.order}; "
        f"every movej at a={_num(acc)}, v={_num(speed)}, r=0 (at rest at each stop)",
        "# The straight joint moves were collision-checked by Vantage from home after each park;",
        "# the first move home is not: jog the arm clear of the part before starting.",
        *(
            f"# WARNING: the move to step {m.step} (viewpoint {m.viewpoint_id}) collides in the "
            f"check ({m.pair}); it needs a detour"
            for m in report.blocked_moves
        ),
        "",
    ]


def _hooks(settle_s: float, trigger_s: float) -> list[str]:
    """The hook functions the main program calls; replace their bodies to fit the cell."""
    return [
        "# Hook: have the part placed as setup `name` says (upright: as planned; flipped:",
        "# turned over onto its top face). Default: the operator places it and presses Continue.",
        "def vantage_setup(name):",
        '  textmsg("vantage: setup ", name)',
        '  popup(str_cat(str_cat("Place the part on the fixture: ", name), '
        '" (flipped: turned over onto its top face). Press Continue when it is seated."), '
        'title="Vantage: setup", blocking=True)',
        "end",
        "",
        "# Hook: turn the turntable to angle_rad (rad, about the fixture's z axis) and wait until",
        "# it is there. Default: target in output float register 0, a pulse on standard digital",
        "# output 1, then wait for standard digital input 1 (in position; the table's controller",
        "# must drop it within the pulse). REPLACE with the turntable's own command.",
        "def vantage_turntable(angle_rad):",
        '  textmsg("vantage: turntable to rad ", angle_rad)',
        "  write_output_float_register(0, angle_rad)",
        "  set_standard_digital_out(1, True)",
        "  sleep(0.1)",
        "  set_standard_digital_out(1, False)",
        "  while not get_standard_digital_in(1):",
        "    sync()",
        "  end",
        "end",
        "",
        f"# Hook: image one step. Default: wait {_num(settle_s)} s for vibration to die down,",
        "# then hold standard digital output 0 (the camera's hardware trigger) high for",
        f"# {_num(trigger_s)} s, the exposure.",
        "def vantage_capture(step):",
        '  textmsg("vantage: capture step ", step)',
        f"  sleep({_num(settle_s)})",
        "  set_standard_digital_out(0, True)",
        f"  sleep({_num(trigger_s)})",
        "  set_standard_digital_out(0, False)",
        "end",
        "",
    ]


def _body(report: ExecutionReport, speed: float, acc: float) -> list[str]:
    """The main program's statements: park, hooks, move and capture per step, as driven."""
    home = tuple(float(x) for x in HOME_Q)

    def movej(q: Sequence[float]) -> str:
        return f"  movej([{', '.join(_num(x) for x in q)}], a={_num(acc)}, v={_num(speed)}, r=0)"

    blocked = {m.step: m.pair for m in report.blocked_moves}
    lines = ["  # home first", movej(home)]
    at_home, setup, angle = True, None, None
    for s in report.steps:
        changes_setup = s.setup != setup
        turns = angle is None or abs(s.turntable_rad - angle) > _SAME_ANGLE_RAD
        lines.append(
            f"  # step {s.step}: viewpoint {s.viewpoint_id}, setup {s.setup}, "
            f"turntable {_num(s.turntable_rad)} rad"
        )
        if (changes_setup or turns) and not at_home:
            lines += ["  # park: the part is placed or turned clear of the arm", movej(home)]
        if changes_setup:
            lines.append(f'  vantage_setup("{s.setup}")')
        if turns:
            lines.append(f"  vantage_turntable({_num(s.turntable_rad)})")
        if s.step in blocked:
            lines.append(f"  # WARNING: this move collides in Vantage's check ({blocked[s.step]})")
        lines += [movej(s.q), f"  vantage_capture({s.step})"]
        at_home, setup, angle = False, s.setup, s.turntable_rad
    return lines


def _num(x: float) -> str:
    """A float as URScript reads it: the shortest round-trip form, without an exponent."""
    x = float(x)
    if not math.isfinite(x):
        raise URScriptError(f"{x} cannot be written in URScript: every number must be finite")
    text = repr(x)
    if "e" in text:  # fixed point: exponent notation is not documented for URScript
        text = f"{x:.20f}".rstrip("0")
        text += "0" if text.endswith(".") else ""
    return "0.0" if text == "-0.0" else text


def joint_targets_csv(report: ExecutionReport) -> str:
    """One row per step: its identity, setup, turntable angle and joint target (rad)."""
    head = "step,viewpoint_id,setup,turntable_rad,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad"
    rows = [
        ",".join(
            [str(s.step), str(s.viewpoint_id), _csv_name(s.setup), repr(s.turntable_rad)]
            + [repr(float(x)) for x in s.q]
        )
        for s in report.steps
    ]
    return "\n".join([head, *rows]) + "\n"


def camera_poses_csv(report: ExecutionReport, hand_eye: ArrayLike | None = None) -> str:
    """One row per step: the camera's optical frame in the robot base frame, by forward
    kinematics of the step's joints and the flange → camera transform.

    Position in metres; orientation as a rotation vector (axis times angle, rad), the UR
    controller's pose convention ``p[x, y, z, rx, ry, rz]``.

    Args:
        report: an executed plan.
        hand_eye: flange → camera optical frame (4, 4); default :class:`~.cell.Cell`'s, the
            one the bridge executes with.
    """
    from scipy.spatial.transform import Rotation

    eye = Cell().hand_eye if hand_eye is None else np.asarray(hand_eye, dtype=float)
    head = (
        "step,viewpoint_id,setup,turntable_rad,x_m,y_m,z_m,rotvec_x_rad,rotvec_y_rad,rotvec_z_rad"
    )
    rows = []
    for s in report.steps:
        pose = forward(s.q) @ eye
        rotvec = Rotation.from_matrix(pose[:3, :3]).as_rotvec()
        values = [float(x) for x in (*pose[:3, 3], *rotvec)]
        rows.append(
            ",".join(
                [str(s.step), str(s.viewpoint_id), _csv_name(s.setup), repr(s.turntable_rad)]
                + [repr(x) for x in values]
            )
        )
    return "\n".join([head, *rows]) + "\n"


def _csv_name(name: str) -> str:
    """A CSV field: quoted when it holds a comma, a quote or a line break."""
    if any(c in name for c in ',"\n\r'):
        return '"' + name.replace('"', '""') + '"'
    return name


def read_urscript(text: str) -> list[ReadStep]:
    """The movej targets and hook calls of a script :func:`urscript` wrote, in order.

    Raises:
        URScriptError: the text does not start with :data:`MAGIC`, has no main function, or its
            main function holds a line our writer does not write (with its line number).
    """
    lines = text.splitlines()
    if not lines or lines[0] != MAGIC:
        raise URScriptError(
            f"not a Vantage URScript program: its first line must be {MAGIC!r}; read only "
            "scripts that `vantage export urscript` wrote"
        )
    try:
        start = lines.index(f"def {_MAIN}():")
        end = lines.index("end", start)
    except ValueError:
        raise URScriptError(
            f"not a Vantage URScript program: no `def {_MAIN}():` … `end` block"
        ) from None
    if [line for line in lines[end + 1 :] if line.strip()] != [f"{_MAIN}()"]:
        raise URScriptError(f"not a Vantage URScript program: it must end with `{_MAIN}()`")
    return list(_statements(lines, start + 1, end))


def _statements(lines: list[str], start: int, end: int) -> Iterator[ReadStep]:
    """The main function's statements from line ``start`` to ``end`` (0-based, exclusive)."""
    for number in range(start, end):
        line = lines[number]
        if not line.strip() or line.startswith("  #"):
            continue
        if m := _MOVEJ.fullmatch(line):
            values = [float(x) for x in m.groups()]
            yield ReadStep("movej", q=tuple(values[:6]), a=values[6], v=values[7])
        elif m := _SETUP.fullmatch(line):
            yield ReadStep("setup", setup=m.group(1))
        elif m := _TURN.fullmatch(line):
            yield ReadStep("turntable", angle_rad=float(m.group(1)))
        elif m := _CAPTURE.fullmatch(line):
            yield ReadStep("capture", step=int(m.group(1)))
        else:
            raise URScriptError(
                f"line {number + 1} is not a statement Vantage writes: {line.strip()!r}; the "
                "script was edited or is not ours"
            )
