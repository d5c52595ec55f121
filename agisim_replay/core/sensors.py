"""Magnetometer, barometer and differential-pressure (airspeed) sensors (DESIGN §1: several
sensors from one truth; core stages beside :mod:`imu_errors`: pure, chunked, carried).

Truth, per IMU sample, from the IMU instance's pose (b_I) and the airframe's (b_c):

* magnetic field: the earth's field ``B_n`` (NED, T) at the IMU's position, from the World
  Magnetic Model (``field = "wmm"``, the pygeomag package, at one knot a second of stream time,
  see :class:`FieldModel`), the IGRF-13 tilted dipole (``"dipole"``), or a constant
  ``[N, E, D]`` T; resolved in b_I: ``B_bI = C_bI_n^T B_n``;
* static pressure and air temperature: the ISA (ICAO standard atmosphere) at the IMU's height
  (ellipsoidal height taken as geopotential altitude: no geoid, as the rest of the tool);
* differential pressure of a pitot along the **airframe** x axis: ``q = ½ ρ u |u|`` with
  ``u = x_bc · C_bc_n^T (v_n - wind_n)`` the forward air-relative speed (incompressible; ρ from
  the ISA), which PX4 and ArduPilot turn back into airspeed with the same formula.

Measurement: ``y = S x + b + b_turn_on + b_GM(t) + w``, then quantised to ``lsb`` when set:
S a scale/soft-iron matrix (the magnetometer's 3×3, else a scalar), b a fixed offset (hard iron),
b_turn_on drawn once from the seed, b_GM a first-order Gauss–Markov drift, w white noise whose SD
is the datasheet's RMS noise *per output sample* (the outputs pick samples at their own rate, so
what an autopilot receives has that SD). Random numbers: one generator per process, keys from
:data:`SENSOR_KEYS` in the instance's seed stream (:func:`imu_errors.spawn_key`), carried, so
chunked draws equal one-shot draws and no value repeats bit for bit while the vehicle is still.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from ..errors import UsageError
from .imu_errors import gauss_markov, spawn_key

Array = np.ndarray

#: SeedSequence spawn keys of the sensors' random processes (IMU errors use 0-99, GNSS 1000+)
SENSOR_KEYS = {
    "mag_white": 2000, "mag_gm": 2001, "mag_turn_on": 2002,
    "baro_white": 2010, "baro_gm": 2011, "baro_turn_on": 2012, "temp_white": 2013, "temp_turn_on": 2014,
    "temp_gm": 2015,
    "dp_white": 2020, "dp_gm": 2021, "dp_turn_on": 2022,
}
SENSORS = ("mag", "baro", "airspeed")

# ICAO standard atmosphere (Doc 7488): sea level, lapse rate, gas constant, tropopause
ISA_P0, ISA_T0, ISA_LAPSE, ISA_R, ISA_G0 = 101325.0, 288.15, 0.0065, 287.053, 9.80665
ISA_H_TROPO, ISA_T_TROPO = 11000.0, 216.65
ISA_P_TROPO = ISA_P0 * (ISA_T_TROPO / ISA_T0) ** (ISA_G0 / (ISA_R * ISA_LAPSE))

# IGRF-13 main-field dipole coefficients, epoch 2020.0, nT
IGRF13_G10, IGRF13_G11, IGRF13_H11 = -29404.8, -1450.9, 4652.5
GEOMAG_REF_RADIUS_M = 6371200.0


# ---------------------------------------------------------------------- truth models
def isa(h_m: Array) -> tuple[Array, Array, Array]:
    """ISA pressure (Pa), temperature (K) and density (kg/m³) at geopotential height h (m), to 20 km."""
    h = np.clip(np.asarray(h_m, dtype=float), -500.0, 20000.0)
    T_trop = ISA_T0 - ISA_LAPSE * h
    p_trop = ISA_P0 * (T_trop / ISA_T0) ** (ISA_G0 / (ISA_R * ISA_LAPSE))
    p_strat = ISA_P_TROPO * np.exp(-ISA_G0 * (h - ISA_H_TROPO) / (ISA_R * ISA_T_TROPO))
    T = np.where(h <= ISA_H_TROPO, T_trop, ISA_T_TROPO)
    p = np.where(h <= ISA_H_TROPO, p_trop, p_strat)
    return p, T, p / (ISA_R * T)


def isa_altitude(p_pa: Array) -> Array:
    """Inverse of :func:`isa`: pressure altitude (m) of static pressure p (Pa)."""
    p = np.asarray(p_pa, dtype=float)
    h_trop = ISA_T0 / ISA_LAPSE * (1.0 - (p / ISA_P0) ** (ISA_R * ISA_LAPSE / ISA_G0))
    h_strat = ISA_H_TROPO - ISA_R * ISA_T_TROPO / ISA_G0 * np.log(p / ISA_P_TROPO)
    return np.where(p >= ISA_P_TROPO, h_trop, h_strat)


def dipole_field_ned(lat_rad: Array, lon_rad: Array, h_m: Array) -> Array:
    """IGRF-13 (2020) dipole field, NED, nT, on a spherical earth of radius 6371.2 km."""
    theta = 0.5 * np.pi - np.asarray(lat_rad, dtype=float)  # colatitude (spherical approx.)
    lam = np.asarray(lon_rad, dtype=float)
    k = (GEOMAG_REF_RADIUS_M / (GEOMAG_REF_RADIUS_M + np.asarray(h_m, dtype=float))) ** 3
    a = IGRF13_G11 * np.cos(lam) + IGRF13_H11 * np.sin(lam)
    b_r = 2.0 * k * (IGRF13_G10 * np.cos(theta) + a * np.sin(theta))
    b_theta = k * (IGRF13_G10 * np.sin(theta) - a * np.cos(theta))
    b_lam = k * (IGRF13_G11 * np.sin(lam) - IGRF13_H11 * np.cos(lam))
    return np.stack([-b_theta, b_lam, -b_r], axis=-1)


def decimal_year(t_unix_s: float) -> float:
    """Decimal year (UTC) of a Unix time in s."""
    d = _dt.datetime.fromtimestamp(t_unix_s, tz=_dt.UTC)
    start = _dt.datetime(d.year, 1, 1, tzinfo=_dt.UTC)
    end = _dt.datetime(d.year + 1, 1, 1, tzinfo=_dt.UTC)
    return d.year + (d - start).total_seconds() / (end - start).total_seconds()


class FieldModel:
    """The earth's magnetic field ``B_n`` (N, 3) T at geodetic points: ``"wmm"`` (pygeomag),
    ``"dipole"`` or a constant NED vector (T). ``year``: decimal year for the WMM (None: from the
    stream's epoch when it has one, else 2025.5).

    The WMM (~1 ms a point in pygeomag) is evaluated at knots: the first sample of every
    ``KNOT_S`` of stream time, and extrapolated linearly from the last two knots in between. The
    knots depend on the stream alone, so the field does not depend on the chunking; the field
    changes by < 1 nT per km, so the extrapolation error is far below a magnetometer's noise.
    A model object carries its knots: one per stream.
    """

    KNOT_S = 1.0

    def __init__(self, spec: Any = "wmm", year: float | None = None) -> None:
        self.year = year
        self.const: Array | None = None
        self._geomag: Any = None
        self._knots: list[tuple[float, Array]] = []  # the last two (t_s, B_n)
        self._last_m: float | None = None
        if isinstance(spec, str):
            spec = spec.strip().lower()
            if spec not in ("wmm", "dipole"):
                raise UsageError(f"magnetic field must be wmm, dipole or N,E,D (T), got {spec!r}")
        else:
            v = np.asarray(spec, dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise UsageError(f"magnetic field must be wmm, dipole or N,E,D (T), got {spec!r}")
            self.const = v
        self.spec = spec if isinstance(spec, str) else "constant"

    def field_n(self, lat_rad: Array, lon_rad: Array, h_m: Array, t_s: Array, t0_ns: int = 0) -> Array:
        """Field (N, 3) T NED at the samples (positions and stream times ``t_s`` of epoch t0_ns)."""
        n = len(lat_rad)
        if self.const is not None:
            return np.broadcast_to(self.const, (n, 3)).copy()
        if self.spec == "dipole":
            return dipole_field_ned(lat_rad, lon_rad, h_m) * 1e-9
        t = np.asarray(t_s, dtype=float)
        if self._knots and t[0] < self._knots[-1][0]:  # the stream clock went back: start again
            self._knots, self._last_m = [], None
        m = np.floor(t / self.KNOT_S + 1e-9)
        prev = np.empty_like(m)
        prev[0] = np.nan if self._last_m is None else self._last_m
        prev[1:] = m[:-1]
        new = np.flatnonzero(m != prev)
        self._last_m = float(m[-1])
        knot_t = [k[0] for k in self._knots]
        knot_b = [k[1] for k in self._knots]
        for k in new.tolist():
            knot_t.append(float(t[k]))
            knot_b.append(self._wmm(float(lat_rad[k]), float(lon_rad[k]), float(h_m[k]), t0_ns, float(t[k])))
        kt, kb = np.array(knot_t), np.array(knot_b)
        j = np.searchsorted(kt, t + 1e-12, side="right") - 1  # the latest knot at or before each sample
        base = kb[j]
        slope = np.zeros((n, 3))
        has = j >= 1
        if has.any():
            jj = j[has]
            slope[has] = (kb[jj] - kb[jj - 1]) / (kt[jj] - kt[jj - 1])[:, None]
        self._knots = list(zip(knot_t[-2:], knot_b[-2:], strict=True))
        return base + slope * (t - kt[j])[:, None]

    def _wmm(self, lat: float, lon: float, h: float, t0_ns: int, t_s: float) -> Array:
        if self._geomag is None:
            from pygeomag import GeoMag  # a runtime dependency; pure Python

            self._geomag = GeoMag()
        yr = self.year if self.year is not None else (
            decimal_year((t0_ns + t_s * 1e9) * 1e-9) if t0_ns > 0 else 2025.5)
        r = self._geomag.calculate(glat=math.degrees(lat), glon=math.degrees(lon), alt=h * 1e-3, time=yr,
                                   allow_date_outside_lifespan=True)
        return np.array([r.x, r.y, r.z]) * 1e-9  # nT -> T


def forward_airspeed(C_bc_n: Array, v_n: Array, wind_n: Array) -> Array:
    """Forward air-relative speed u (N,) m/s along the airframe x axis: x_bc · C_bc_n^T (v_n - wind_n)."""
    air_n = np.asarray(v_n, dtype=float) - np.asarray(wind_n, dtype=float)
    return np.einsum("ni,ni->n", np.asarray(C_bc_n, dtype=float)[:, :, 0], air_n)


def dynamic_pressure(u_mps: Array, rho: Array) -> Array:
    """Pitot differential pressure (Pa) of forward air speed u: ½ ρ u |u| (incompressible)."""
    u = np.asarray(u_mps, dtype=float)
    return 0.5 * np.asarray(rho, dtype=float) * u * np.abs(u)


# ---------------------------------------------------------------------- error model
@dataclass(frozen=True)
class SensorParams:
    """Errors of one sensor of ``width`` 1 (scalar) or 3 (vector) components, in its unit
    (T, Pa or K); vectors broadcast from a float. ``scale``: (w, w) matrix S (soft iron for the
    magnetometer; identity by default); ``offset`` fixed bias (hard iron); ``bias_sd`` turn-on
    bias SD; ``white_sd`` white noise SD per output sample; ``gm_sd``/``gm_tau_s`` Gauss–Markov
    drift; ``lsb`` output resolution (0: none, the value is sent as a float)."""

    width: int = 1
    scale: Any = None
    offset: Any = 0.0
    bias_sd: Any = 0.0
    white_sd: Any = 0.0
    gm_sd: Any = 0.0
    gm_tau_s: Any = 300.0
    lsb: Any = 0.0

    def __post_init__(self) -> None:
        w = self.width
        if w not in (1, 3):
            raise UsageError(f"sensor width must be 1 or 3, got {w!r}")
        for name in ("offset", "bias_sd", "white_sd", "gm_sd", "gm_tau_s", "lsb"):
            raw = getattr(self, name)
            try:
                v = np.broadcast_to(np.asarray(raw, dtype=float), (w,)).copy()
            except (ValueError, TypeError) as err:
                raise UsageError(f"sensor parameter {name} must be a number or {w} numbers, got {raw!r}") from err
            if not np.all(np.isfinite(v)) or (name != "offset" and np.any(v < 0)):
                raise UsageError(f"sensor parameter {name} must be finite{'' if name == 'offset' else ' and >= 0'}, "
                                 f"got {raw!r}")
            if name == "gm_tau_s" and np.any(v <= 0):
                raise UsageError(f"sensor parameter gm_tau_s must be > 0, got {raw!r}")
            object.__setattr__(self, name, v)
        S = np.eye(w) if self.scale is None else np.asarray(self.scale, dtype=float)
        if S.ndim == 0:
            S = np.eye(w) * float(S)
        if S.shape != (w, w) or not np.all(np.isfinite(S)):
            raise UsageError(f"sensor parameter scale must be a {w}x{w} matrix, got {self.scale!r}")
        object.__setattr__(self, "scale", S)


@dataclass
class SensorCarry:
    """The random generators, the turn-on bias and the Gauss–Markov state of one sensor."""

    white: np.random.Generator
    gm: np.random.Generator
    turn_on: Array
    gm_state: Array


def sensor_carry(params: SensorParams, seed: int, stream: int, keys: tuple[int, int, int]) -> SensorCarry:
    """Start-of-run carry: generators for (white, drift, turn-on) process keys, the turn-on bias
    drawn, the drift from its stationary distribution."""
    def rng(key: int) -> np.random.Generator:
        return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=spawn_key(key, stream))))

    w = params.width
    turn = rng(keys[2]).standard_normal(w) * params.bias_sd
    gm = rng(keys[1])
    return SensorCarry(rng(keys[0]), gm, turn, params.gm_sd * gm.standard_normal(w))


def apply_sensor_errors(true: Array, dt_s: float, params: SensorParams, carry: SensorCarry) -> tuple[Array, SensorCarry]:
    """Measured values (N, w) from the true ones (N, w) at samples ``dt_s`` apart (see the
    module docstring); sequential draws from the carried generators (chunked == one-shot)."""
    x = np.asarray(true, dtype=float).reshape(len(true), params.width)
    n = x.shape[0]
    y = x @ params.scale.T + params.offset + carry.turn_on
    if np.any(params.gm_sd):
        b, gm_state = gauss_markov(carry.gm.standard_normal((n, params.width)), params.gm_sd, params.gm_tau_s,
                                    dt_s, carry.gm_state)
        y = y + b
        carry = replace(carry, gm_state=gm_state)
    if np.any(params.white_sd):
        y = y + carry.white.standard_normal((n, params.width)) * params.white_sd
    if np.any(params.lsb):
        safe = np.where(params.lsb > 0, params.lsb, 1.0)
        y = np.where(params.lsb > 0, np.round(y / safe) * safe, y)
    return y, carry


def with_overrides(params: SensorParams, overrides: dict[str, Any], what: str) -> SensorParams:
    """``params`` with fields from ``overrides`` (config); unknown keys are a UsageError."""
    known = {f.name for f in fields(params)} - {"width"}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise UsageError(f"unknown {what} option(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    return replace(params, **overrides)


# ---------------------------------------------------------------------- the stage
@dataclass
class SensorSetup:
    """Which sensors an IMU instance carries and their parameters (see :mod:`sensor_presets`).

    mag, baro, temp, airspeed: SensorParams or None (off); field_model: the magnetic field;
    wind_n_mps: (3,) m/s NED wind for the airspeed.
    """

    mag: SensorParams | None = None
    baro: SensorParams | None = None
    temp: SensorParams | None = None
    airspeed: SensorParams | None = None
    field_model: FieldModel = field(default_factory=FieldModel)
    wind_n_mps: Array = field(default_factory=lambda: np.zeros(3))

    @property
    def extra_fields(self) -> dict[str, int]:
        """The ImuChunk.extra columns this setup adds (name -> width)."""
        out: dict[str, int] = {}
        if self.mag is not None:
            out["mag_bI_T"] = 3
        if self.baro is not None:
            out["baro_pressure_pa"] = 1
            out["baro_temperature_k"] = 1
        if self.airspeed is not None:
            out["diff_pressure_pa"] = 1
            out["airspeed_mps"] = 1
        return out


class SensorStream:
    """The sensors of one IMU instance over a chunk stream: per chunk, the ``extra`` columns
    ``mag_bI_T`` (N, 3) T in b_I, ``baro_pressure_pa``, ``baro_temperature_k``,
    ``diff_pressure_pa`` (measured) and ``airspeed_mps`` (the true forward air-relative speed
    along the airframe x axis, m/s)."""

    def __init__(self, setup: SensorSetup, seed: int, stream: int = 0) -> None:
        self.setup = setup
        k = SENSOR_KEYS
        self._carry: dict[str, SensorCarry] = {}
        for name, params, keys in (("mag", setup.mag, ("mag_white", "mag_gm", "mag_turn_on")),
                                   ("baro", setup.baro, ("baro_white", "baro_gm", "baro_turn_on")),
                                   ("temp", setup.temp, ("temp_white", "temp_gm", "temp_turn_on")),
                                   ("airspeed", setup.airspeed, ("dp_white", "dp_gm", "dp_turn_on"))):
            if params is not None:
                self._carry[name] = sensor_carry(params, seed, stream, (k[keys[0]], k[keys[1]], k[keys[2]]))

    def extra(self, chunk: Any) -> dict[str, Array]:
        s = self.setup
        imu = chunk.imu
        n = len(chunk)
        dt = float(chunk.dt_s[0]) if n else 0.0
        out: dict[str, Array] = {}
        if n == 0:
            return {k: np.zeros((0, w)) if w > 1 else np.zeros(0) for k, w in s.extra_fields.items()}
        p_true = T_true = rho = None
        if s.baro is not None or s.airspeed is not None:
            p_true, T_true, rho = isa(imu.h_m)
        if s.mag is not None:
            B_n = s.field_model.field_n(imu.lat_rad, imu.lon_rad, imu.h_m, chunk.t_s, chunk.t0_ns)
            B_b = np.einsum("nji,nj->ni", np.asarray(imu.C_b_n, dtype=float), B_n)
            out["mag_bI_T"], self._carry["mag"] = apply_sensor_errors(B_b, dt, s.mag, self._carry["mag"])
        if s.baro is not None:
            assert p_true is not None and T_true is not None
            p, self._carry["baro"] = apply_sensor_errors(p_true[:, None], dt, s.baro, self._carry["baro"])
            out["baro_pressure_pa"] = p[:, 0]
            if s.temp is not None:
                T, self._carry["temp"] = apply_sensor_errors(T_true[:, None], dt, s.temp, self._carry["temp"])
                out["baro_temperature_k"] = T[:, 0]
            else:
                out["baro_temperature_k"] = T_true
        if s.airspeed is not None:
            assert rho is not None
            plat = chunk.platform
            u = forward_airspeed(plat.C_b_n, plat.v_n, s.wind_n_mps)
            q, self._carry["airspeed"] = apply_sensor_errors(dynamic_pressure(u, rho)[:, None], dt, s.airspeed,
                                                             self._carry["airspeed"])
            out["diff_pressure_pa"] = q[:, 0]
            out["airspeed_mps"] = u
        return out


__all__ = ["isa", "isa_altitude", "dipole_field_ned", "decimal_year", "FieldModel", "forward_airspeed",
           "dynamic_pressure", "SensorParams", "SensorCarry", "sensor_carry", "apply_sensor_errors",
           "with_overrides", "SensorSetup", "SensorStream", "SENSOR_KEYS", "SENSORS"]
