"""``synthetic:`` built-in analytic motions, evaluated exactly at any time.

``synthetic:static``, ``synthetic:straight``, ``synthetic:turn`` with query parameters
(degrees at this edge): ``lat`` (32), ``lon`` (52), ``h`` (m, 1500), ``speed`` (m/s),
``heading`` (deg, 0), ``climb`` (m/s), ``turn_rate`` (deg/s), ``bank`` (deg; a turn defaults
to the coordinated bank atan(V·ω/g)), ``roll``/``pitch`` (deg, static attitude),
``duration`` (s, 600), ``epoch_ns`` (stream epoch, 0).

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
from ...core.trajectory import GeodeticTrajectory
from ...errors import UsageError
from ...plugins import Segment, TruthSource

MOTIONS: dict[str, dict[str, float]] = {
    "static": {"speed": 0.0, "climb": 0.0, "turn_rate": 0.0},
    "straight": {"speed": 60.0, "climb": 0.0, "turn_rate": 0.0},
    "turn": {"speed": 60.0, "climb": 1.0, "turn_rate": 3.0},
}
COMMON = {"lat": 32.0, "lon": 52.0, "h": 1500.0, "heading": 0.0, "duration": 600.0,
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
            raise UsageError(f"unknown synthetic motion {name!r} (known: {', '.join(MOTIONS)})")
        p = {**COMMON, **MOTIONS[name]}
        for k, v in query.items():
            if k not in p:
                raise UsageError(f"unknown synthetic parameter {k!r} (known: {', '.join(sorted(p))})")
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
        psi = psi0 + w * t
        s_psi, c_psi = np.sin(psi), np.cos(psi)  # once each: this runs at every evaluation
        if w != 0.0:
            N = V / w * (s_psi - math.sin(psi0))
            E = V / w * (math.cos(psi0) - c_psi)
        else:
            N, E = V * t * math.cos(psi0), V * t * math.sin(psi0)
        Nd, Ed = V * c_psi, V * s_psi
        Ndd, Edd = -V * w * s_psi, V * w * c_psi
        z = np.zeros_like(t)
        lat = (L0 + kN * N, kN * Nd, kN * Ndd)
        lon = (lam0 + kE * E, kE * Ed, kE * Edd)
        h = (h0 + p["climb"] * t, np.full_like(t, p["climb"]), z)
        rpy = np.empty((len(t), 3))
        if V > 0:
            g = 9.80665
            rpy[:, 0] = math.radians(p["bank"]) if math.isfinite(p["bank"]) else math.atan2(V * w, g)
            rpy[:, 1] = math.atan2(p["climb"], V)
        else:
            rpy[:, 0], rpy[:, 1] = math.radians(p["roll"]), math.radians(p["pitch"])
        rpy[:, 2] = psi
        rpy_d = np.zeros((len(t), 3))
        rpy_d[:, 2] = w
        return lat, lon, h, (rpy, rpy_d, np.zeros_like(rpy))

    def segments(self) -> Iterator[Segment]:
        traj = GeodeticTrajectory(self._fn, 0.0, self.params["duration"])
        yield Segment(int(self.params["epoch_ns"]), iter([traj]), f"synthetic:{self.motion}")
