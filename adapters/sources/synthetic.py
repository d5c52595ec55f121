"""``synthetic:`` built-in analytic motions, evaluated exactly at any time.

``synthetic:static``, ``synthetic:straight``, ``synthetic:turn`` with query parameters
(degrees at this edge): ``lat`` (32), ``lon`` (52), ``h`` (m, 1500), ``speed`` (m/s),
``heading`` (deg, 0), ``climb`` (m/s), ``turn_rate`` (deg/s), ``bank`` (deg; a turn defaults
to the coordinated bank atan(V·ω/g)), ``roll``/``pitch`` (deg, static attitude),
``duration`` (s, 60), ``epoch_ns`` (stream epoch, 0).

The path is laid in a local north/east/down offset from the start, mapped to latitude and
longitude with the start point's radii (so the motion is exactly analytic; the speed is the
nominal one to within the change of the radii along the path, < 0.1 %). Attitude: yaw follows
the heading (ψ0 + ω t), pitch = atan2(climb, speed), roll = bank.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any
from urllib.parse import parse_qsl

import numpy as np

from ...core import earth
from ...core.jit import kernel, sincos
from ...core.trajectory import GeodeticTrajectory
from ...errors import UsageError, did_you_mean
from ...plugins import Segment, TruthSource

MOTIONS: dict[str, dict[str, float]] = {
    "static": {"speed": 0.0, "climb": 0.0, "turn_rate": 0.0},
    "straight": {"speed": 60.0, "climb": 0.0, "turn_rate": 0.0},
    "turn": {"speed": 60.0, "climb": 1.0, "turn_rate": 3.0},
}
COMMON = {"lat": 32.0, "lon": 52.0, "h": 1500.0, "heading": 0.0, "duration": 60.0,
          "roll": 0.0, "pitch": 0.0, "bank": math.nan, "epoch_ns": 0.0}


def parse_query(spec: str) -> tuple[str, dict[str, str]]:
    """``'scheme:name?a=1&b=2'`` -> (``'name'``, {"a": "1", "b": "2"})."""
    body = spec.split(":", 1)[1] if ":" in spec else spec
    name, _, query = body.partition("?")
    return name, dict(parse_qsl(query, keep_blank_values=True, strict_parsing=False))


class SyntheticSource(TruthSource):
    """Analytic static / straight / turning flight (see the module docstring)."""

    def __init__(self, spec: str, options: dict[str, Any]) -> None:
        super().__init__(spec, options)
        name, query = parse_query(spec)
        if name not in MOTIONS:
            raise UsageError(f"unknown synthetic motion {name!r}{did_you_mean(name, MOTIONS)} (known: {', '.join(MOTIONS)})")
        p = {**COMMON, **MOTIONS[name]}
        for k, v in query.items():
            if k not in p:
                raise UsageError(f"unknown synthetic parameter {k!r}{did_you_mean(k, p)} (known: {', '.join(sorted(p))})")
            try:
                p[k] = float(v)
            except ValueError as err:
                raise UsageError(f"synthetic parameter {k} must be a number, got {v!r}") from err
            if not math.isfinite(p[k]):
                raise UsageError(f"synthetic parameter {k} must be finite, got {v!r}")
        if p["duration"] <= 0:
            raise UsageError("synthetic parameter duration must be > 0")
        if p["speed"] < 0:
            raise UsageError("synthetic parameter speed must be >= 0")
        self.motion = name
        self.params = p

    def describe(self) -> dict[str, Any]:
        return {"name": self.spec, "motion": self.motion, "params": dict(self.params)}

    def duration_hint_s(self) -> float:
        return float(self.params["duration"])

    def _fn(self, t: np.ndarray) -> Any:
        p = self.params
        L0, lam0, h0 = math.radians(p["lat"]), math.radians(p["lon"]), p["h"]
        V, w = p["speed"], math.radians(p["turn_rate"])
        psi0 = math.radians(p["heading"])
        R_N0, R_E0 = earth.radii(L0)
        kN, kE = 1.0 / (R_N0 + h0), 1.0 / ((R_E0 + h0) * math.cos(L0))
        if V > 0:
            bank = math.radians(p["bank"]) if math.isfinite(p["bank"]) else math.atan2(V * w, 9.80665)
            roll, pitch = bank, math.atan2(p["climb"], V)
        else:
            roll, pitch = math.radians(p["roll"]), math.radians(p["pitch"])
        t = np.ascontiguousarray(t, dtype=float)
        geo = np.empty((9, len(t)))
        rpy = np.empty((3, len(t), 3))
        psi = psi0 + w * t
        _motion_rows(t, psi, *sincos(psi), L0, lam0, h0, V, w, psi0, kN, kE, p["climb"], roll, pitch, geo, rpy)
        return (geo[0], geo[1], geo[2]), (geo[3], geo[4], geo[5]), (geo[6], geo[7], geo[8]), (rpy[0], rpy[1], rpy[2])

    def segments(self) -> Iterator[Segment]:
        traj = GeodeticTrajectory(self._fn, 0.0, self.params["duration"])
        yield Segment(int(self.params["epoch_ns"]), iter([traj]), f"synthetic:{self.motion}")


@kernel
def _motion_rows(t, psi_, s_psi, c_psi, L0, lam0, h0, V, w, psi0, kN, kE, climb, roll, pitch, geo, rpy):  # pragma: no cover - compiled
    """Rows of the analytic motion: heading psi0 + w t at speed V (a circle of radius V/w, or a
    straight line for w = 0) climbing at ``climb``; geo = (lat, lat', lat'', lon, lon', lon'',
    h, h', h''), rpy = (angles, rates, accelerations) with constant roll and pitch."""
    s0, c0 = np.sin(psi0), np.cos(psi0)
    for k in range(t.shape[0]):
        psi, sp, cp = psi_[k], s_psi[k], c_psi[k]
        if w != 0.0:
            N, E = V / w * (sp - s0), V / w * (c0 - cp)
        else:
            N, E = V * t[k] * c0, V * t[k] * s0
        geo[0, k], geo[1, k], geo[2, k] = L0 + kN * N, kN * (V * cp), kN * (-V * w * sp)
        geo[3, k], geo[4, k], geo[5, k] = lam0 + kE * E, kE * (V * sp), kE * (V * w * cp)
        geo[6, k], geo[7, k], geo[8, k] = h0 + climb * t[k], climb, 0.0
        rpy[0, k, 0], rpy[0, k, 1], rpy[0, k, 2] = roll, pitch, psi
        rpy[1, k, 0], rpy[1, k, 1], rpy[1, k, 2] = 0.0, 0.0, w
        rpy[2, k, 0], rpy[2, k, 1], rpy[2, k, 2] = 0.0, 0.0, 0.0
