"""IMU parameters in datasheet units: parse ``gyro_arw=0.15deg/sqrt(h)`` (pint) and print them.

Every IMU error parameter has an SI unit (the core's) and the unit datasheets give it in. A
value given as text with a unit is converted to SI with pint; a bare number is SI as before.
A lone ``g`` (also ``mg``, ``ug``, ``µg``) is standard gravity 9.80665 m/s², never a gram —
IMU datasheets write accelerations that way — and ``sqrt(X)`` may be written for ``X**0.5``.
"""

from __future__ import annotations

import functools
import re
from typing import Any

import numpy as np

from .errors import UsageError

#: IMU parameter -> (SI unit, datasheet unit, what it is); pint spellings
IMU_UNITS: dict[str, tuple[str, str, str]] = {
    "b_a": ("m/s**2", "mg", "fixed accelerometer bias"),
    "b_g": ("rad/s", "deg/h", "fixed gyro bias"),
    "b_a_sd": ("m/s**2", "mg", "accelerometer turn-on bias SD"),
    "b_g_sd": ("rad/s", "deg/h", "gyro turn-on bias SD"),
    "M_a": ("", "ppm", "accelerometer scale factor and cross-coupling (3x3)"),
    "M_g": ("", "ppm", "gyro scale factor and cross-coupling (3x3)"),
    "G_g": ("rad*s/m", "deg/h/g", "g-dependent gyro bias (3x3)"),
    "accel_vrw": ("m/s**1.5", "m/s/sqrt(h)", "velocity random walk (white accelerometer noise)"),
    "gyro_arw": ("rad/s**0.5", "deg/sqrt(h)", "angle random walk (white gyro noise)"),
    "accel_bi_sd": ("m/s**2", "ug", "accelerometer bias instability (Gauss-Markov SD)"),
    "gyro_bi_sd": ("rad/s", "deg/h", "gyro bias instability (Gauss-Markov SD)"),
    "accel_bi_tau_s": ("s", "s", "accelerometer bias instability correlation time"),
    "gyro_bi_tau_s": ("s", "s", "gyro bias instability correlation time"),
    "accel_rw": ("m/s**2.5", "ug/sqrt(s)", "accelerometer bias random walk"),
    "gyro_rrw": ("rad/s**1.5", "deg/h/sqrt(h)", "rate random walk (gyro bias random walk)"),
    "accel_lsb_mps2": ("m/s**2", "mg", "accelerometer resolution (LSB)"),
    "gyro_lsb_rps": ("rad/s", "deg/s", "gyro resolution (LSB)"),
    "accel_range_mps2": ("m/s**2", "g", "accelerometer range"),
    "gyro_range_rps": ("rad/s", "deg/s", "gyro range"),
}

_G = re.compile(r"(?<![A-Za-z_])(µg|μg|ug|mg|g)(?![A-Za-z_0-9])")
_G_FACTOR = {"µg": "1e-6", "μg": "1e-6", "ug": "1e-6", "mg": "1e-3", "g": "1"}
_SQRT = re.compile(r"sqrt\(([^()]*)\)")


@functools.lru_cache(maxsize=1)
def _registry() -> Any:
    import pint

    return pint.UnitRegistry()


def _pint_text(text: str) -> str:
    text = _SQRT.sub(r"(\1)**0.5", text.replace("√", "sqrt"))
    text = re.sub(r"sqrt([A-Za-z]+)", r"(\1)**0.5", text)  # sqrth, sqrtHz
    return _G.sub(lambda m: f"({_G_FACTOR[m.group(1)]}*standard_gravity)", text)


def to_si(name: str, value: Any) -> Any:
    """IMU parameter ``name``'s value in SI: numbers and arrays as they are; text with a unit
    (``"0.15 deg/sqrt(h)"``, ``"[3, 3, 5] deg/h"``) converted; UsageError naming the parameter
    when the unit does not fit."""
    if not isinstance(value, str) or name not in IMU_UNITS:
        return value
    si = IMU_UNITS[name][0]
    m = re.match(r"\s*(\[[^\]]*\])\s*(.*)$", value)
    try:
        ureg = _registry()
        if m:  # an array with one unit
            nums = [float(x) for x in m.group(1).strip("[]").split(",") if x.strip()]
            factor = ureg.Quantity(1.0, _pint_text(m.group(2)) or "dimensionless").to(si or "dimensionless").magnitude
            return [v * factor for v in nums]
        q = ureg.Quantity(_pint_text(value))
        return float(q.to(si or "dimensionless").magnitude)
    except Exception as err:  # pint raises several kinds (undefined unit, dimensionality, syntax)
        raise UsageError(f"IMU parameter {name}={value!r}: {err} (expected a number in {si or 'no unit'} "
                         f"or a value with a unit like {IMU_UNITS[name][1]})") from err


def datasheet_value(name: str, value_si: Any) -> np.ndarray:
    """``value_si`` of parameter ``name`` in its datasheet unit (same shape)."""
    si, unit, _ = IMU_UNITS[name]
    if si == unit:
        return np.asarray(value_si, dtype=float)
    one = _registry().Quantity(_pint_text(f"1 {unit}")).to(si or "dimensionless").magnitude  # SI per unit
    return np.asarray(value_si, dtype=float) / one
