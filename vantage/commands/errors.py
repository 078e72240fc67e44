"""The error boundary of ``vantage``: any exception a command raises as one line for a person.

Exit codes: 2 when the command as given cannot work (an option's value, a name or file it gives,
or that file's content: change the command); 1 when a right command failed (no cluster, the
queue's storage, a failed job, a bug). `explain` renders settings errors with the flag that set
the field (`vantage.options.flag_of`) and adds the command to run where the library cannot.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from common.errors import CameraError, MeshError, UnitsError, VantageError

if TYPE_CHECKING:
    from pydantic import BaseModel

M = TypeVar("M", bound="BaseModel")

__all__ = ["USAGE", "CommandError", "Problem", "explain", "first_problem", "read_model"]

#: Exit code of a command that cannot work as given; 1 is a command that failed.
USAGE = 2

#: Settings models whose fields the command line sets, one flag per field.
_SETTINGS = {"PlanSettings", "ExecuteSettings"}

#: Refusals of the cluster that are about the request itself, not the cluster.
_USAGE_REFUSALS = {
    "malformed",
    "too_large",
    "unknown_version",
    "not_found",
    "conflict",
    "over_limit",
}


class CommandError(VantageError):
    """Raised when a command cannot do what was asked (the message says why); ``usage`` when
    the command as given cannot work."""

    def __init__(self, message: str, *, usage: bool = False) -> None:
        self.usage = usage
        super().__init__(message)


@dataclass(frozen=True)
class Problem:
    """What the user reads (one line, no traceback) and the exit code."""

    message: str
    exit_code: int


def explain(exc: BaseException) -> Problem:
    """The one line and exit code of an exception a command raised."""
    from pydantic import ValidationError

    if isinstance(exc, ValidationError):
        return _validation(exc)
    if isinstance(exc, VantageError):
        return _vantage(exc)
    if isinstance(exc, TimeoutError):  # a wait that ran out: the message says what for
        return Problem(str(exc), 1)
    if isinstance(exc, FileNotFoundError) and exc.filename is not None:
        return Problem(f"{exc.filename}: no such file or directory: check the path", USAGE)
    if isinstance(exc, OSError) and exc.filename is not None:
        return Problem(f"{exc.filename}: {exc.strerror}", 1)
    return Problem(
        f"internal error ({type(exc).__name__}: {exc}): this is a bug; run the command again "
        "with --debug for the traceback and report it",
        1,
    )


def _vantage(exc: VantageError) -> Problem:
    """A Vantage error in the command line's terms."""
    from common.bus import BusError, NoReplyError, NoRouterError
    from common.wire import WireError
    from services.dispatcher.store import StoreError

    if isinstance(exc, NoRouterError):
        return Problem(f"{exc}: start one with `vantage up` (or pass --connect)", 1)
    if isinstance(exc, NoReplyError):
        denied = (
            ", and that this certificate's role may ask it (vantage certs list)"
            if exc.secure
            else ""
        )
        return Problem(
            f"no dispatcher answered on {exc.key} within {exc.timeout_s:g} s: start the "
            f"cluster with `vantage up`, or check --connect and --namespace{denied}",
            1,
        )
    if isinstance(exc, StoreError):
        option = "--store" if "://" in str(getattr(exc, "data_dir", "")) else "--data-dir"
        return Problem(f"{exc} ({option})", 1)
    if isinstance(exc, WireError):
        usage = exc.reply.error in _USAGE_REFUSALS
        return Problem(f"the cluster refused: {exc.reply.message}", USAGE if usage else 1)
    if isinstance(exc, CommandError):
        return Problem(str(exc), USAGE if exc.usage else 1)
    if isinstance(exc, MeshError | UnitsError | CameraError | BusError):
        return Problem(str(exc), USAGE)
    return Problem(str(exc), 1)


def first_problem(exc: Any) -> str:
    """A pydantic `ValidationError`'s first problem, where it is and how many follow:
    ``schema: Field required, and 12 more problems``."""
    errors = exc.errors(include_url=False)
    where = ".".join(map(str, errors[0]["loc"]))
    more = f", and {len(errors) - 1} more problems" if len(errors) > 1 else ""
    return f"{where + ': ' if where else ''}{_message(errors[0])}{more}"


def _validation(exc: Any) -> Problem:
    """A pydantic error: a settings field as its flag ("--regions must be >= 1, got 0"),
    anything else as the model and its first problem."""
    errors = exc.errors(include_url=False)
    first = errors[0]
    if exc.title not in _SETTINGS:
        return Problem(f"invalid {exc.title}: {first_problem(exc)}", 1)
    from vantage.options import flag_of

    more = f" (and {len(errors) - 1} more problems)" if len(errors) > 1 else ""
    if not first["loc"]:  # a check across fields: its message says what to change
        return Problem(_message(first) + more, USAGE)
    flag = flag_of(str(first["loc"][0]))
    return Problem(f"{flag} {_expected(first)}, got {_shown(first['input'])}{more}", USAGE)


def _expected(error: dict[str, Any]) -> str:
    """What a constraint asks for: ``must be > 4``, or pydantic's own words."""
    bounds = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    ctx = error.get("ctx") or {}
    for key, sign in bounds.items():
        if key in ctx and error["type"].startswith(("greater", "less")):
            return f"must be {sign} {_shown(ctx[key])}"
    return f"is invalid ({_message(error)})"


def _message(error: dict[str, Any]) -> str:
    """Pydantic's message without its ``Value error,`` prefix."""
    return re.sub(r"^(Value|Assertion) error, ", "", str(error["msg"]))


def _shown(value: object) -> str:
    """A value as the user typed it: ``0.0`` as ``0``."""
    return f"{value:g}" if isinstance(value, float) else str(value)


def read_model(path: Path, model: type[M], *, noun: str, kind: str, fix: str) -> M:
    """The JSON file ``path`` as ``model`` (a pydantic model); a missing, unreadable or other
    file is a usage `CommandError` naming it (as ``noun``, or not ``kind``), its first
    problem and ``fix``."""
    from pydantic import ValidationError

    try:
        text = path.read_text()
    except FileNotFoundError:
        raise CommandError(f"{path}: no such {noun}: {fix}", usage=True) from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) else "not text"
        raise CommandError(f"{path}: cannot read it ({reason}): {fix}", usage=True) from None
    try:
        return model.model_validate_json(text)
    except ValidationError as exc:
        raise CommandError(
            f"{path} is not {kind} ({first_problem(exc)}): {fix}", usage=True
        ) from None
