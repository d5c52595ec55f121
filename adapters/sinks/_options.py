"""Option parsing shared by the sinks: numbers from URL queries or config tables, one-line errors."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ...errors import UsageError

Array = np.ndarray


def as_int(section: str, name: str, v: Any, lo: int, hi: int) -> int:
    """``v`` as an integer in lo..hi (strings may be 0x.. hex); UsageError naming ``section`` ``name``."""
    try:
        i = int(str(v).strip(), 0) if isinstance(v, str) else int(v)
    except (TypeError, ValueError) as err:
        raise UsageError(f"{section} option {name} must be an integer, got {v!r}") from err
    if isinstance(v, float) and v != i:
        raise UsageError(f"{section} option {name} must be an integer, got {v!r}")
    if not lo <= i <= hi:
        raise UsageError(f"{section} option {name} must be in {lo}..{hi}, got {i}")
    return i


def as_float(section: str, name: str, v: Any, lo: float = 0.0) -> float:
    """``v`` as a finite float >= lo; UsageError naming ``section`` ``name``."""
    try:
        f = float(v)
    except (TypeError, ValueError) as err:
        raise UsageError(f"{section} option {name} must be a number, got {v!r}") from err
    if not math.isfinite(f) or f < lo:
        raise UsageError(f"{section} option {name} must be a finite number >= {lo}, got {v!r}")
    return f


# --- converters of the form conv(value, name), for tables of options (the SITL bridges) ----


def as_bool(value: Any, name: str) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off", ""):
        return False
    raise UsageError(f"option {name} must be true or false, got {value!r}")


def _finite_float(value: Any, name: str, ok: Callable[[float], bool], want: str) -> float:
    """``value`` as a finite float for which ``ok`` holds; else UsageError "must be ``want``"."""
    try:
        out = float(value)
    except (TypeError, ValueError) as err:
        raise UsageError(f"option {name} must be a number, got {value!r}") from err
    if not (math.isfinite(out) and ok(out)):
        raise UsageError(f"option {name} must be {want}, got {value!r}")
    return out


def as_positive_float(value: Any, name: str) -> float:
    return _finite_float(value, name, lambda x: x > 0, "a positive number")


def as_nonnegative_float(value: Any, name: str) -> float:
    return _finite_float(value, name, lambda x: x >= 0, "a number >= 0")


def as_vector(value: Any, name: str, n: int = 3) -> Array:
    items = value.split(",") if isinstance(value, str) else list(value)
    try:
        out = np.array([float(v) for v in items], dtype=float)
    except (TypeError, ValueError) as err:
        raise UsageError(
            f"option {name} must be {n} comma-separated numbers, got {value!r}"
        ) from err
    if out.shape != (n,) or not np.all(np.isfinite(out)):
        raise UsageError(f"option {name} must be {n} comma-separated numbers, got {value!r}")
    return out


def as_choice(choices: tuple[str, ...]) -> Callable[[Any, str], str]:
    def conv(value: Any, name: str) -> str:
        text = str(value).strip().lower()
        if text not in choices:
            raise UsageError(f"option {name} must be one of {', '.join(choices)}, got {value!r}")
        return text

    return conv


def collect_options(
    spec: dict[str, tuple[Callable[[Any, str], Any], Any]],
    query: dict[str, str],
    options: dict[str, Any],
    where: str,
) -> dict[str, Any]:
    """Merge config options and URL query (the URL wins); unknown keys are a UsageError."""
    merged = {k: v for k, v in options.items() if k not in ("overwrite", "quiet")}
    merged.update(query)
    unknown = sorted(set(merged) - set(spec))
    if unknown:
        raise UsageError(
            f"unknown option(s) {', '.join(unknown)} for {where} (known: {', '.join(sorted(spec))})"
        )
    out: dict[str, Any] = {}
    for key, (conv, default) in spec.items():
        out[key] = conv(merged[key], key) if key in merged else default
    return out
