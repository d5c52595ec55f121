"""Where a gimbal meets its limits: travel stops, rate limit, a command it cannot reach, a
saturated stabilise loop.

A gimbal profile with servo limits (``stabilize``) feeds every chunk's joint angles, rates and
commands to a :class:`LimitMonitor`; at the end of the run the monitor says, per axis, how long
the joint sat at a travel stop or at its rate limit and how long the command lay outside the
travel — the time in which the loop cannot do what it is asked, so the pointing error grows.
Pure bookkeeping on whole arrays (no I/O); the profile reports the lines, the pipeline prints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

Array = np.ndarray
AXES = ("pan", "tilt", "roll")
#: a joint within this of a stop sits at the stop (rad): soft stops brake the joint onto the
#: stop over a few samples, so it comes within ~rate·dt of it, far below this
TRAVEL_TOL_RAD = 1e-3
#: a joint rate within this fraction of the limit rides the limit
RATE_TOL = 1e-6


@dataclass
class LimitMonitor:
    """Per-axis samples at a travel stop, at the rate limit, with the command beyond travel,
    and (counted by the stabilise loop itself, :meth:`add_saturation`) with the loop saturated.

    angle_min, angle_max (3,) rad; rate_max (3,) rad/s; accel_max (3,) rad/s² (inf = none).
    """

    angle_min: Array
    angle_max: Array
    rate_max: Array
    accel_max: Array = field(default_factory=lambda: np.full(3, math.inf))
    samples: int = 0
    dt_s: float = 0.0
    at_travel: Array = field(default_factory=lambda: np.zeros(3, dtype=np.int64))
    at_rate: Array = field(default_factory=lambda: np.zeros(3, dtype=np.int64))
    cmd_outside: Array = field(default_factory=lambda: np.zeros(3, dtype=np.int64))
    first_t_s: Array = field(default_factory=lambda: np.full(3, math.nan))
    worst_error_rad: float = 0.0
    #: samples with the lagged torque command beyond accel_max, with the rate loop's
    #: integrator at its ±accel_max clamp (2, 3)
    saturated: Array = field(default_factory=lambda: np.zeros((2, 3), dtype=np.int64))

    @property
    def active(self) -> bool:
        return bool(np.any(np.isfinite(self.angle_min) | np.isfinite(self.angle_max) | np.isfinite(self.rate_max)
                           | np.isfinite(self.accel_max)))

    def add_saturation(self, t_s: Array, torque: Array, integrator: Array, first: Array) -> None:
        """A chunk's samples (3,) per axis at the torque limit and with the integrator at its
        clamp, and the index of each axis's first such sample in the chunk (-1: none); t_s (N,)
        s are the chunk's times (call after :meth:`add` of the same chunk)."""
        self.saturated[0] += np.asarray(torque, dtype=np.int64)
        self.saturated[1] += np.asarray(integrator, dtype=np.int64)
        for j in range(3):
            if first[j] >= 0 and not self.first_t_s[j] <= t_s[first[j]]:
                self.first_t_s[j] = float(t_s[first[j]])

    def add(self, t_s: Array, dt_s: float, theta_rad: Array, rate_rps: Array, cmd_rad: Array,
            error_rad: Array | None = None) -> None:
        """Count one chunk: t_s (N,) s, joint angles, rates and commands (N, 3)."""
        if not self.active or len(t_s) == 0:
            return
        self.samples += len(t_s)
        self.dt_s = float(dt_s)
        travel = ((theta_rad <= self.angle_min + TRAVEL_TOL_RAD) | (theta_rad >= self.angle_max - TRAVEL_TOL_RAD))
        rate = np.abs(rate_rps) >= self.rate_max * (1.0 - RATE_TOL)
        outside = (cmd_rad < self.angle_min) | (cmd_rad > self.angle_max)
        hit = travel | rate | outside
        self.at_travel += travel.sum(axis=0)
        self.at_rate += rate.sum(axis=0)
        self.cmd_outside += outside.sum(axis=0)
        for j in range(3):
            if math.isnan(self.first_t_s[j]) and hit[:, j].any():
                self.first_t_s[j] = float(t_s[int(np.argmax(hit[:, j]))])
        if error_rad is not None and hit.any():
            self.worst_error_rad = max(self.worst_error_rad, float(np.max(np.asarray(error_rad)[hit.any(axis=1)])))

    def warnings(self) -> list[str]:
        """One line per axis that met a limit (empty when none did)."""
        out = []
        for j, ax in enumerate(AXES):
            parts = []
            if self.at_travel[j]:
                stops = "/".join(f"{math.degrees(v):g}°" for v in (self.angle_min[j], self.angle_max[j])
                                 if math.isfinite(v))
                parts.append(f"at its travel stop ({stops}) for {self.at_travel[j] * self.dt_s:.1f} s")
            if self.cmd_outside[j]:
                parts.append(f"commanded beyond its travel for {self.cmd_outside[j] * self.dt_s:.1f} s")
            if self.at_rate[j]:
                parts.append(f"at its rate limit ({self.rate_max[j]:g} rad/s) for {self.at_rate[j] * self.dt_s:.1f} s")
            if self.saturated[0, j]:
                parts.append(f"at its torque limit ({self.accel_max[j]:g} rad/s², the stabilise loop saturated) for "
                             f"{self.saturated[0, j] * self.dt_s:.1f} s")
            if self.saturated[1, j]:
                parts.append(f"with its rate-loop integrator at the clamp for {self.saturated[1, j] * self.dt_s:.1f} s")
            if parts:
                share = 100.0 * max(self.at_travel[j], self.cmd_outside[j], self.at_rate[j],
                                    *self.saturated[:, j]) / max(self.samples, 1)
                worst = f"; pointing error there up to {self.worst_error_rad:.3g} rad" if self.worst_error_rad else ""
                out.append(f"gimbal {ax} {', '.join(parts)} ({share:.0f} % of the run, from t = "
                           f"{self.first_t_s[j]:.1f} s): the loop cannot follow the command there{worst}")
        return out
