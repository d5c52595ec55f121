"""``motion:FILE.toml`` (or ``motion:FILE.csv``): a scripted flight, evaluated analytically.

A motion file gives an initial state and then segments of commands, like gnss-ins-sim's motion
definitions (see ``docs/motion.md``, ``samples/survey.toml``)::

    [initial]
    lat_deg = 47.3977     # geodetic, degrees at this edge
    lon_deg = 8.5456
    h_m = 500.0           # ellipsoidal height
    speed_mps = 0.0       # ground speed along the heading
    heading_deg = 0.0     # course over ground, from north through east
    climb_mps = 0.0       # vertical speed, up positive
    attitude = "level"    # "coordinated" (fixed wing, default) or "level" (multirotor)
    blend_s = 1.0         # how long a change of rate takes (C² joins)
    epoch_ns = 0          # stream epoch

    [[segment]]
    duration_s = 10.0
    speed_mps = 12.0      # reach 12 m/s by the end of the segment (or: accel_mps2 = ...)
    turn_rate_dps = 0.0   # heading rate (or: heading_deg / turn_deg targets)
    climb_mps = 0.0       # vertical speed target (or: climb_accel_mps2 = ...)

Each command is a *rate* (``accel_mps2``, ``turn_rate_dps``, ``climb_accel_mps2``: held for the
segment, default 0) or a *target* (``speed_mps``, ``heading_deg``, ``turn_deg``, ``climb_mps``,
``roll_deg``, ``pitch_deg``, ``yaw_deg``: reached by the end of the segment, or after ``ramp_s``,
along the quintic smoothstep 10x³ − 15x⁴ + 6x⁵, which starts and ends with zero rate and zero
acceleration). At every segment start the rate and acceleration of each channel are blended from
what the previous segment left over ``blend_s`` (the same smoothstep): speed, heading, vertical
speed and attitude are twice continuously differentiable, so the specific force and the angular
rate are continuous and exact mode integrates them to rounding.

Attitude: ``coordinated`` (fixed wing): yaw = heading, pitch = flight-path angle atan2(climb,
speed), roll = the coordinated bank atan(V·ω/g₀) (g₀ = 9.80665 m/s², as ``synthetic:turn``);
``level`` (multirotor): yaw = heading unless a segment holds ``yaw_deg``, roll and pitch 0
unless a segment holds ``roll_deg`` / ``pitch_deg``.

Path: north and east offsets are the integrals of V cos ψ and V sin ψ (Gauss–Legendre, 8 nodes
per knot interval of at most 0.5 s: exact to rounding for these polynomial-in-time integrands),
mapped to latitude and longitude with the start point's radii (as ``synthetic:``: the ground speed
is the nominal one to within the change of the radii along the path); the height is the integral
of the vertical speed (exact). Position, velocity, acceleration, attitude, rates and angular
accelerations are mutually consistent: every derivative is analytic.

The CSV form has one row per table: a header naming ``kind`` and the keys above, a row of kind
``initial``, then rows of kind ``segment`` (empty cells: not given).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.polynomial import Polynomial

from ...core import earth
from ...core.trajectory import GeodeticTrajectory
from ...errors import InputError, UsageError, finite_number
from ...plugins import Segment, TruthSource
from ...tomlfile import check_keys, read_toml

G0 = 9.80665
INITIAL_KEYS = {"lat_deg": 0.0, "lon_deg": 0.0, "h_m": 0.0, "speed_mps": 0.0, "heading_deg": 0.0,
                "climb_mps": 0.0, "roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": math.nan,
                "attitude": "coordinated", "blend_s": 1.0, "epoch_ns": 0}
SEGMENT_KEYS = ("duration_s", "ramp_s", "accel_mps2", "speed_mps", "turn_rate_dps", "heading_deg", "turn_deg",
                "climb_accel_mps2", "climb_mps", "roll_deg", "pitch_deg", "yaw_deg")
#: per channel: the rate key (unit conversion) and its target keys
_SMOOTH = Polynomial([0.0, 0.0, 0.0, 10.0, -15.0, 6.0])  # S(x), S(0)=S'(0)=S''(0)=0, S(1)=1, S'(1)=S''(1)=0
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


@dataclass
class _Piece:
    t0: float
    t1: float
    p: list[Polynomial]  # value and 3 derivatives, in (t - t0)


class _Channel:
    """A C² function of time made of polynomial pieces (value and derivatives up to the 3rd)."""

    def __init__(self, x0: float) -> None:
        self.pieces: list[_Piece] = []
        self.x0 = x0

    def end_state(self, t: float) -> tuple[float, float, float]:
        if not self.pieces:
            return self.x0, 0.0, 0.0
        pc = self.pieces[-1]
        d = t - pc.t0
        return float(pc.p[0](d)), float(pc.p[1](d)), float(pc.p[2](d))

    def add(self, t0: float, dur: float, base: Polynomial, blend_s: float, ramp: float | None = None) -> None:
        """Append a segment [t0, t0 + dur] following ``base`` (local time; base(0) is moved to the
        channel's value at t0) up to ``ramp`` (default dur) and its linear continuation after,
        with the first and second derivative mismatch at t0 blended out over ``blend_s``."""
        ramp = dur if ramp is None else ramp
        x, dx, ddx = self.end_state(t0)
        base = base - Polynomial([base(0.0) - x])  # start where the channel is
        after = Polynomial([float(base(ramp)) - float(base.deriv(1)(ramp)) * ramp, float(base.deriv(1)(ramp))])
        d1 = dx - float(base.deriv(1)(0.0))
        d2 = ddx - float(base.deriv(2)(0.0))
        b = min(blend_s, dur) if (d1 != 0.0 or d2 != 0.0) else 0.0
        corr = None
        if b > 0:
            fade = Polynomial([1.0]) - _SMOOTH(Polynomial([0.0, 1.0 / b]))
            corr = Polynomial([0.0, d1, 0.5 * d2]) * fade
        cuts = sorted({0.0, dur, *(u for u in (b, ramp) if 0.0 < u < dur)})
        for u0, u1 in zip(cuts[:-1], cuts[1:], strict=True):
            f = base if u0 < ramp else after
            if corr is not None and u0 < b:
                f = f + corr
            self._push(t0 + u0, t0 + u1, f(Polynomial([u0, 1.0])))

    def _push(self, t0: float, t1: float, poly: Polynomial) -> None:
        self.pieces.append(_Piece(t0, t1, [poly, poly.deriv(1), poly.deriv(2), poly.deriv(3)]))

    def eval(self, t: np.ndarray, order: int = 3) -> list[np.ndarray]:
        """[value, d/dt, ..., d^order/dt^order] at ``t`` (within the channel's span)."""
        out = [np.empty_like(t) for _ in range(order + 1)]
        starts = np.array([pc.t0 for pc in self.pieces])
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.pieces) - 1)
        for i in np.unique(idx):
            sel = idx == i
            pc = self.pieces[i]
            d = t[sel] - pc.t0
            for k in range(order + 1):
                out[k][sel] = pc.p[k](d)
        return out

    def breaks(self) -> list[float]:
        return [pc.t0 for pc in self.pieces] + ([self.pieces[-1].t1] if self.pieces else [])


def _target(dx: float, ramp: float) -> Polynomial:
    """Local-time polynomial from 0 to dx over ``ramp`` s along the smoothstep (held after it by
    :meth:`_Channel.add`)."""
    return _SMOOTH(Polynomial([0.0, 1.0 / ramp])) * dx


def _num(table: dict[str, Any], key: str, where: str) -> float | None:
    if key not in table or table[key] is None or table[key] == "":
        return None
    if isinstance(table[key], bool):
        raise UsageError(f"{where}: {key} must be a number, got {table[key]!r}")
    return finite_number(f"{where}: {key}", table[key])


class MotionScript:
    """The parsed, built motion: channels and the knot table of the horizontal path."""

    def __init__(self, initial: dict[str, Any], segments: list[dict[str, Any]], name: str) -> None:
        if not isinstance(initial, dict):
            raise UsageError(f"{name}: [initial] must be a table")
        check_keys(initial, INITIAL_KEYS, f"[initial] of {name}")
        ini = dict(INITIAL_KEYS)
        for k in INITIAL_KEYS:
            if k == "attitude":
                continue
            v = _num(initial, k, f"{name} [initial]")
            if v is not None:
                ini[k] = v
        mode = initial.get("attitude", "coordinated")
        if mode not in ("coordinated", "level"):
            raise UsageError(f"{name} [initial]: attitude must be 'coordinated' or 'level', got {mode!r}")
        if not -90.0 <= ini["lat_deg"] <= 90.0:
            raise UsageError(f"{name} [initial]: lat_deg must be within [-90, 90], got {ini['lat_deg']}")
        if ini["speed_mps"] < 0 or ini["blend_s"] < 0:
            raise UsageError(f"{name} [initial]: speed_mps and blend_s must be >= 0")
        if not segments:
            raise UsageError(f"{name}: a motion needs at least one [[segment]]")
        self.name, self.mode, self.ini = name, mode, ini
        self.epoch_ns = int(ini["epoch_ns"])
        blend = float(ini["blend_s"])
        rad = math.radians
        self.V = _Channel(ini["speed_mps"])
        self.psi = _Channel(rad(ini["heading_deg"]))
        self.w = _Channel(ini["climb_mps"])
        self.att = {"roll": _Channel(rad(ini["roll_deg"])), "pitch": _Channel(rad(ini["pitch_deg"]))}
        yaw0 = ini["yaw_deg"]
        self.yaw_held = [math.isfinite(yaw0)]  # per segment: yaw held (level mode) or = heading
        self.att["yaw"] = _Channel(rad(yaw0) if math.isfinite(yaw0) else rad(ini["heading_deg"]))
        t = 0.0
        for i, seg in enumerate(segments):
            where = f"{name} segment {i + 1}"
            if not isinstance(seg, dict):
                raise UsageError(f"{where} must be a table")
            unknown = sorted(set(seg) - set(SEGMENT_KEYS))
            if unknown:
                raise UsageError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(SEGMENT_KEYS)})")
            vals = {k: _num(seg, k, where) for k in SEGMENT_KEYS}
            dur = vals["duration_s"]
            if dur is None or dur <= 0:
                raise UsageError(f"{where}: duration_s must be > 0")
            ramp = vals["ramp_s"] if vals["ramp_s"] is not None else dur
            if not 0 < ramp <= dur:
                raise UsageError(f"{where}: ramp_s must be in (0, duration_s]")
            self._add(self.V, t, dur, ramp, blend, vals["accel_mps2"], vals["speed_mps"], None, where,
                      ("accel_mps2", "speed_mps"))
            turn = vals["turn_deg"]
            heading = vals["heading_deg"]
            if turn is not None and heading is not None:
                raise UsageError(f"{where}: give heading_deg or turn_deg, not both")
            if heading is not None:  # the shortest way to the heading
                cur = self.psi.end_state(t)[0]
                turn = math.degrees(math.remainder(rad(heading) - cur, 2 * math.pi))
            self._add(self.psi, t, dur, ramp, blend, None if vals["turn_rate_dps"] is None else rad(vals["turn_rate_dps"]),
                      None, None if turn is None else rad(turn), where, ("turn_rate_dps", "heading_deg/turn_deg"))
            self._add(self.w, t, dur, ramp, blend, vals["climb_accel_mps2"], vals["climb_mps"], None, where,
                      ("climb_accel_mps2", "climb_mps"))
            for ax in ("roll", "pitch", "yaw"):
                v = vals[f"{ax}_deg"]
                if v is not None and mode == "coordinated":
                    raise UsageError(f"{where}: {ax}_deg needs attitude = 'level' in [initial] (a coordinated "
                                     "attitude follows the flight path)")
                if ax == "yaw":
                    held = v is not None or (self.yaw_held[-1] and i > 0) or (i == 0 and self.yaw_held[0])
                    self.yaw_held.append(held)
                    if not held:
                        continue
                    if v is not None:
                        cur = self.att["yaw"].end_state(t)[0]
                        v = math.degrees(cur + math.remainder(rad(v) - cur, 2 * math.pi))
                self._add(self.att[ax], t, dur, ramp, blend, None, None if v is None else rad(v), None, where,
                          ("", f"{ax}_deg"))
            t += dur
        self.t_end = t
        if any(not h for h in self.yaw_held) and any(self.yaw_held):
            raise UsageError(f"{name}: once a segment holds yaw_deg, every later one does (or none does)")
        self._check_speed()
        self._knots()

    @staticmethod
    def _add(ch: _Channel, t: float, dur: float, ramp: float, blend: float, rate: float | None,
             target: float | None, delta: float | None, where: str, keys: tuple[str, str]) -> None:
        given = [x is not None for x in (rate, target, delta)]
        if sum(given) > 1:
            raise UsageError(f"{where}: give {keys[0]} or {keys[1]}, not both")
        if target is not None:
            delta = target - ch.end_state(t)[0]
        if delta is not None:
            ch.add(t, dur, _target(delta, ramp), blend, ramp)
        else:
            ch.add(t, dur, Polynomial([0.0, rate or 0.0]), blend)

    def _check_speed(self) -> None:
        t = np.linspace(0.0, self.t_end, max(1000, int(self.t_end * 20)))
        v = self.V.eval(t, 0)[0]
        if np.min(v) < -1e-9:
            k = int(np.argmin(v))
            raise UsageError(f"{self.name}: the speed becomes negative ({v[k]:.3f} m/s at t = {t[k]:.2f} s)")

    # ---------------------------------------------------------------- path
    def _knots(self) -> None:
        br = sorted(set(self.V.breaks() + self.psi.breaks()))
        knots = [0.0]
        for a, b in zip(br[:-1], br[1:], strict=True):
            n = max(1, int(math.ceil((b - a) / 0.5)))
            knots += list(np.linspace(a, b, n + 1)[1:])
        self.knots = np.array(knots)
        a, b = self.knots[:-1], self.knots[1:]
        ne = self._gl(a, b)
        self.ne_knots = np.vstack([np.zeros((1, 2)), np.cumsum(ne, axis=0)])

    def _ne_rate(self, t: np.ndarray) -> np.ndarray:
        V = self.V.eval(t, 0)[0]
        psi = self.psi.eval(t, 0)[0]
        return np.column_stack([V * np.cos(psi), V * np.sin(psi)])

    def _gl(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """∫_a^b (V cos ψ, V sin ψ) dt (n, 2) by 8-node Gauss–Legendre."""
        mid, half = 0.5 * (a + b), 0.5 * (b - a)
        tn = (mid[:, None] + half[:, None] * _GL_X[None, :]).ravel()
        r = self._ne_rate(tn).reshape(len(a), len(_GL_X), 2)
        return half[:, None] * np.einsum("k,nkc->nc", _GL_W, r)

    def ne(self, t: np.ndarray) -> np.ndarray:
        """North and east offsets (n, 2) m from the start."""
        i = np.clip(np.searchsorted(self.knots, t, side="right") - 1, 0, len(self.knots) - 2)
        return self.ne_knots[i] + self._gl(self.knots[i], t)

    # ---------------------------------------------------------------- geodetic triples
    def geodetic(self, t: np.ndarray) -> Any:
        """(lat, lon, h, rpy) triples of value and two derivatives (GeodeticTrajectory's fn)."""
        t = np.asarray(t, float)
        L0, lam0 = math.radians(self.ini["lat_deg"]), math.radians(self.ini["lon_deg"])
        h0 = self.ini["h_m"]
        R_N0, R_E0 = earth.radii(L0)
        kN, kE = 1.0 / (R_N0 + h0), 1.0 / ((R_E0 + h0) * math.cos(L0))
        V, V1, V2, V3 = self.V.eval(t)
        psi, w1, w2, w3 = self.psi.eval(t)  # heading and its derivatives (w1 = turn rate)
        vz, vz1, _, _ = self.w.eval(t)
        cp, sp = np.cos(psi), np.sin(psi)
        ne = self.ne(t)
        vN, vE = V * cp, V * sp
        aN, aE = V1 * cp - V * w1 * sp, V1 * sp + V * w1 * cp
        lat = (L0 + kN * ne[:, 0], kN * vN, kN * aN)
        lon = (lam0 + kE * ne[:, 1], kE * vE, kE * aE)
        h = (h0 + self._height(t), vz, vz1)
        rpy = self._attitude(t, V, V1, V2, psi, w1, w2, w3, vz, vz1)
        return lat, lon, h, rpy

    def _height(self, t: np.ndarray) -> np.ndarray:
        """∫_0^t w dt, exactly (the pieces' antiderivatives)."""
        out = np.empty_like(t)
        acc, ends = 0.0, []
        for pc in self.w.pieces:
            ends.append(acc)
            acc += float(pc.p[0].integ()(pc.t1 - pc.t0))
        starts = np.array([pc.t0 for pc in self.w.pieces])
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.w.pieces) - 1)
        for i in np.unique(idx):
            sel = idx == i
            pc = self.w.pieces[i]
            out[sel] = ends[i] + pc.p[0].integ()(t[sel] - pc.t0)
        return out

    def _attitude(self, t: np.ndarray, V: np.ndarray, V1: np.ndarray, V2: np.ndarray, psi: np.ndarray,
                  w1: np.ndarray, w2: np.ndarray, w3: np.ndarray, vz: np.ndarray, vz1: np.ndarray) -> Any:
        n = len(t)
        ang, rate, acc = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        if self.mode == "coordinated":
            # roll = atan(x), x = V ω / g0
            x = V * w1 / G0
            x1 = (V1 * w1 + V * w2) / G0
            x2 = (V2 * w1 + 2.0 * V1 * w2 + V * w3) / G0
            q = 1.0 + x * x
            ang[:, 0], rate[:, 0], acc[:, 0] = np.arctan(x), x1 / q, (x2 * q - 2.0 * x * x1 * x1) / (q * q)
            # pitch = atan2(vz, V) (vz up), derivatives with vz'' taken from the channel
            vz2 = self.w.eval(t, 2)[2]
            r2 = V * V + vz * vz
            safe = np.where(r2 > 0, r2, 1.0)
            num1 = vz1 * V - vz * V1
            num2 = vz2 * V - vz * V2
            ang[:, 1] = np.arctan2(vz, V)
            rate[:, 1] = np.where(r2 > 0, num1 / safe, 0.0)
            acc[:, 1] = np.where(r2 > 0, (num2 * safe - num1 * (2.0 * V * V1 + 2.0 * vz * vz1)) / (safe * safe), 0.0)
            ang[:, 2], rate[:, 2], acc[:, 2] = psi, w1, w2
            return ang, rate, acc
        for j, ax in enumerate(("roll", "pitch")):
            a, a1, a2, _ = self.att[ax].eval(t)
            ang[:, j], rate[:, j], acc[:, j] = a, a1, a2
        if any(self.yaw_held):
            a, a1, a2, _ = self.att["yaw"].eval(t)
            ang[:, 2], rate[:, 2], acc[:, 2] = a, a1, a2
        else:
            ang[:, 2], rate[:, 2], acc[:, 2] = psi, w1, w2
        return ang, rate, acc


def _read(path: str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    try:
        if path.lower().endswith(".csv"):
            with open(path, encoding="utf-8", newline="") as fh:
                rows = [r for r in csv.DictReader(fh)]
            if not rows or "kind" not in rows[0]:
                raise UsageError(f"{path}: a motion CSV needs a header with a 'kind' column and an 'initial' row")
            initial = [r for r in rows if (r.get("kind") or "").strip() == "initial"]
            segs = [r for r in rows if (r.get("kind") or "").strip() == "segment"]
            other = [r.get("kind") for r in rows if (r.get("kind") or "").strip() not in ("initial", "segment")]
            if other or len(initial) != 1:
                raise UsageError(f"{path}: rows must be one of kind 'initial' then rows of kind 'segment'")

            def clean(r: dict[str, Any]) -> dict[str, Any]:
                return {k.strip(): v.strip() for k, v in r.items() if k and k.strip() != "kind" and v and v.strip()}

            return clean(initial[0]), [clean(r) for r in segs]
    except FileNotFoundError:
        raise UsageError(f"motion file {path} not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"cannot read motion file {path}: {err}") from err
    data = read_toml(path, "motion file")
    unknown = sorted(set(data) - {"initial", "segment"})
    if unknown:
        raise UsageError(f"{path}: unknown table(s) {', '.join(unknown)} (known: initial, segment)")
    segs = data.get("segment", [])
    if not isinstance(segs, list):
        raise UsageError(f"{path}: segments are [[segment]] tables")
    return data.get("initial", {}), segs


class MotionSource(TruthSource):
    """A scripted flight (see the module docstring)."""

    def __init__(self, spec: str, options: dict[str, Any]) -> None:
        super().__init__(spec, options)
        path = spec.split(":", 1)[1] if spec.startswith("motion:") else spec
        self.path = path
        initial, segs = _read(path)
        self.script = MotionScript(initial, segs, path)

    def describe(self) -> dict[str, Any]:
        from ._logcommon import file_sha256

        return {"name": self.spec, "sha256": file_sha256(self.path), "format": "motion",
                "duration_s": self.script.t_end, "attitude": self.script.mode}

    def duration_hint_s(self) -> float:
        return float(self.script.t_end)

    def segments(self) -> Iterator[Segment]:
        traj = GeodeticTrajectory(self.script.geodetic, 0.0, self.script.t_end)
        yield Segment(self.script.epoch_ns, iter([traj]), f"motion:{self.path}")


__all__ = ["MotionSource", "MotionScript", "INITIAL_KEYS", "SEGMENT_KEYS"]
