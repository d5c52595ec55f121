"""Gimbal angle profiles (pan, tilt, roll): analytic angles with first and second derivatives."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import InputError, UsageError, did_you_mean, finite_number
from ..plugins import GimbalProfile, Trajectory
from ..records import GimbalAngles, PlatformState
from .jit import kernel, sincos

Array = np.ndarray
AXES = ("pan", "tilt", "roll")

#: paper Table 3 defaults
SINE_DEFAULTS: dict[str, float] = {
    "pan_amp_rad": math.pi / 6, "tilt_amp_rad": math.pi / 6, "roll_amp_rad": math.pi / 12,
    "pan_period_s": 4.0, "tilt_period_s": 6.0, "roll_period_s": 10.0,
    "pan_offset_rad": 0.0, "tilt_offset_rad": 0.0, "roll_offset_rad": 0.0,
}


def check_options(options: dict[str, Any], allowed: set[str], who: str) -> None:
    """UsageError naming every option of profile ``who`` that is not in ``allowed``."""
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise UsageError(f"unknown gimbal option(s) for {who}: {', '.join(unknown)}{did_you_mean(unknown[0], allowed)} "
                         f"(known: {', '.join(sorted(allowed))})")


def option_number(name: str, raw: Any) -> float:
    """Gimbal option ``name`` as a finite float; UsageError otherwise."""
    return finite_number(f"gimbal option {name}", raw)


class SineProfile(GimbalProfile):
    """Paper Table 3: ``angle = offset + amp * sin(2 pi t / period)`` per axis, t from the stream start.

    Options (gimbal_options): ``<axis>_amp_rad``, ``<axis>_period_s``, ``<axis>_offset_rad``
    for axis in pan, tilt, roll (``_deg`` variants of amp and offset accepted).
    """

    def __init__(self, arg: str, options: dict[str, Any]) -> None:
        opts = dict(SINE_DEFAULTS)
        allowed = set(SINE_DEFAULTS) | {k.replace("_rad", "_deg") for k in SINE_DEFAULTS if k.endswith("_rad")}
        check_options(options, allowed, "sine")
        for k, v in options.items():
            val = option_number(k, v)
            if k.endswith("_deg"):
                opts[k.replace("_deg", "_rad")] = math.radians(val)
            else:
                opts[k] = val
        for ax in AXES:
            if opts[f"{ax}_period_s"] <= 0:
                raise UsageError(f"gimbal option {ax}_period_s must be > 0")
        self.amp = np.array([opts[f"{a}_amp_rad"] for a in AXES])
        self.w = np.array([2 * math.pi / opts[f"{a}_period_s"] for a in AXES])
        self.off = np.array([opts[f"{a}_offset_rad"] for a in AXES])

    def angles(self, t_rel_s: Array, platform: PlatformState, trajectory: Trajectory) -> GimbalAngles:
        t = np.ascontiguousarray(t_rel_s, dtype=float)
        s, c = sincos(t[:, None] * self.w)
        out = np.empty((3, t.shape[0], 3))
        _sine_rows(s, c, self.off, self.amp, self.amp * self.w, -self.amp * self.w**2, out[0], out[1], out[2])
        return GimbalAngles(out[0], out[1], out[2])


class FixedProfile(GimbalProfile):
    """``fixed:PAN,TILT,ROLL`` in degrees: constant angles."""

    def __init__(self, arg: str, options: dict[str, Any]) -> None:
        check_options(options, set(), "fixed")
        try:
            vals = [float(x) for x in arg.split(",")]
        except ValueError as err:
            raise UsageError(f"gimbal fixed:PAN,TILT,ROLL needs three numbers in degrees, got {arg!r}") from err
        if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
            raise UsageError(f"gimbal fixed:PAN,TILT,ROLL needs three finite numbers in degrees, got {arg!r}")
        self.theta = np.radians(vals)

    def angles(self, t_rel_s: Array, platform: PlatformState, trajectory: Trajectory) -> GimbalAngles:
        n = len(np.asarray(t_rel_s))
        z = np.zeros((n, 3))
        return GimbalAngles(np.broadcast_to(self.theta, (n, 3)).copy(), z, z.copy())


class OffProfile(FixedProfile):
    """``off``: zero angles (the IMU is parallel to the platform body)."""

    def __init__(self, arg: str, options: dict[str, Any]) -> None:
        check_options(options, set(), "off")
        self.theta = np.zeros(3)


class SourceProfile(GimbalProfile):
    """``source``: the angles the source carries (log MOUNT_STATUS/MNT, CSV pan/tilt/groll)."""

    def __init__(self, arg: str, options: dict[str, Any]) -> None:
        check_options(options, set(), "source")

    def angles(self, t_rel_s: Array, platform: PlatformState, trajectory: Trajectory) -> GimbalAngles:
        g = trajectory.gimbal(platform.t_s)
        if g is None:
            raise InputError("gimbal profile 'source' needs gimbal angles, but the source carries none")
        return g


@kernel
def _sine_rows(s, c, off, amp, a1, a2, th, th_d, th_dd):  # pragma: no cover - compiled
    """theta = off + amp sin(w t) per axis, with its first and second derivatives, from
    s = sin(w t) and c = cos(w t) (N, 3)."""
    for k in range(s.shape[0]):
        for j in range(3):
            th[k, j] = off[j] + amp[j] * s[k, j]
            th_d[k, j] = a1[j] * c[k, j]
            th_dd[k, j] = a2[j] * s[k, j]
