"""One error hierarchy. The CLI prints ``agisim-replay: error: <message>`` and exits non-zero."""

from __future__ import annotations


class AgisimError(Exception):
    """Base of every error the tool reports to a user (one line, no traceback)."""

    exit_code = 1


class UsageError(AgisimError):
    """Bad command line or configuration (unknown option or key, bad value): exit 2."""

    exit_code = 2


class InputError(AgisimError):
    """Bad input data: missing columns, NaNs, non-monotonic time, gaps, unreadable files."""


class SourceError(AgisimError):
    """A truth source failed (corrupt log, missing messages, simulator failure)."""


class SinkError(AgisimError):
    """A sink failed (cannot write, peer closed, port in use, unreachable host)."""


class PluginError(AgisimError):
    """Unknown source/sink/profile name, or an optional dependency is missing."""


def did_you_mean(word: str, choices: object) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices`` to ``word``, or ``""``."""
    import difflib

    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)  # type: ignore[attr-defined]
    return f" (did you mean {close[0]!r}?)" if close else ""


def finite_number(what: str, raw: object) -> float:
    """``raw`` as a finite float; a UsageError naming ``what`` otherwise."""
    try:
        v = float(raw)  # type: ignore[arg-type]
    except (TypeError, ValueError) as err:
        raise UsageError(f"{what} must be a number, got {raw!r}") from err
    if v != v or v in (float("inf"), float("-inf")):
        raise UsageError(f"{what} must be finite, got {raw!r}")
    return v
