"""Virtual GNSS receiver (paper §2, Fig. 2): position and velocity fixes from the truth.

The measuring point is the IMU on the gimbal's inner frame (the paper's set-up, so the INS
needs no lever-arm compensation) or an antenna at a fixed lever arm on the airframe b_c.

Two error models:

* ``"ls"`` (default) — what Groves' loosely coupled demo does: a 30-satellite constellation
  (6 planes at 55°, circular orbits of radius 26,561.75 km), 10° elevation mask, per satellite
  a constant signal-in-space error (SD 1 m) plus zenith ionosphere (2 m) and troposphere
  (0.2 m) errors scaled by their obliquity factors, white code-tracking noise (1 m) and
  range-rate noise (0.02 m/s) per epoch; the fix error is the least-squares projection
  ``(HᵀH)⁻¹Hᵀ ε`` of those ranging errors through the geometry (with a clock column). The
  satellite biases give a slowly varying, metre-level position error that the INS cannot
  average out (as in Groves' code); the velocity error is white, ~2 cm/s × DOP.
* ``"white"`` — independent white position and velocity errors with per-axis NED SDs.

Randomness is a pure function of ``seed`` and the epoch index ``k`` (fix at ``k / rate_hz``):
per-run biases from ``SeedSequence(seed, spawn_key=(GNSS_KEY,))``, epoch noise in blocks keyed by
``(GNSS_KEY + process, k // 1024)``, so a chunked stream yields exactly the one-shot fixes.
GNSS_KEY (1000) keeps these streams apart from the IMU error processes' spawn keys (0–99),
so the same ``--seed`` never correlates receiver and IMU errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import ins_gnss as ig

Array = np.ndarray
_BLOCK = 1024
GNSS_KEY = 1000  #: spawn-key base of the receiver's random streams (IMU processes use 0-99)


@dataclass(frozen=True)
class GnssConfig:
    """Virtual GNSS settings. Times in s, distances in m, angles in degrees at this edge.

    rate_hz: fix rate; latency_s: delay from time of validity to availability;
    lever_arm_bc_m: None for the IMU point (gimbal inner frame), else the antenna position
    on the airframe, from the b_c origin, resolved in b_c (FRD).
    """

    rate_hz: float = 2.0
    model: str = "ls"
    latency_s: float = 0.0
    lever_arm_bc_m: tuple[float, float, float] | None = None
    # "ls" model (Groves' demo defaults)
    n_sat: int = 30
    orbit_radius_m: float = 2.656175e7
    inclination_deg: float = 55.0
    mask_angle_deg: float = 10.0
    sis_sd_m: float = 1.0
    iono_zenith_sd_m: float = 2.0
    tropo_zenith_sd_m: float = 0.2
    code_sd_m: float = 1.0
    range_rate_sd_mps: float = 0.02
    # "white" model: per-axis NED standard deviations
    pos_sd_m: tuple[float, float, float] = (2.5, 2.5, 2.5)
    vel_sd_mps: tuple[float, float, float] = (0.1, 0.1, 0.1)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"gnss rate_hz must be > 0, got {self.rate_hz!r}")
        if self.model not in ("ls", "white"):
            raise ValueError(f"gnss model must be 'ls' or 'white', got {self.model!r}")
        if not (np.isfinite(self.latency_s) and self.latency_s >= 0):
            raise ValueError(f"gnss latency_s must be >= 0, got {self.latency_s!r}")
        for name in ("sis_sd_m", "iono_zenith_sd_m", "tropo_zenith_sd_m", "code_sd_m",
                     "range_rate_sd_mps"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"gnss {name} must be >= 0")
        for name in ("pos_sd_m", "vel_sd_mps"):
            v = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (3,))
            if not np.all(v >= 0):
                raise ValueError(f"gnss {name} must be >= 0")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if self.lever_arm_bc_m is not None:
            v = np.broadcast_to(np.asarray(self.lever_arm_bc_m, dtype=float), (3,))
            object.__setattr__(self, "lever_arm_bc_m", tuple(float(x) for x in v))

    def error_free(self) -> GnssConfig:
        """The same receiver with every error source set to zero."""
        from dataclasses import replace

        return replace(self, sis_sd_m=0.0, iono_zenith_sd_m=0.0, tropo_zenith_sd_m=0.0,
                       code_sd_m=0.0, range_rate_sd_mps=0.0, pos_sd_m=(0.0,) * 3,
                       vel_sd_mps=(0.0,) * 3)


@dataclass
class GnssFixes:
    """Fixes at M epochs.

    k (M,) epoch index (fix nominally at k / rate_hz); idx (M,) IMU sample index of the time of
    validity; t_valid_s, t_avail_s (M,) s; r_e, v_e (M, 3) ECEF m, m/s; lat_rad, lon_rad,
    h_m (M,); v_n (M, 3) m/s NED; n_sat (M,) satellites used (0 for the white model);
    pos_var_n (M, 3) m² the variances of the position error along north, east, down that the
    error model implies at each epoch (the diagonal of its covariance; an error-free receiver
    gives zeros).
    """

    k: Array
    idx: Array
    t_valid_s: Array
    t_avail_s: Array
    r_e: Array
    v_e: Array
    lat_rad: Array
    lon_rad: Array
    h_m: Array
    v_n: Array
    n_sat: Array
    pos_var_n: Array
    extra: dict[str, Any] = field(default_factory=dict)


def epoch_samples(t_s: Array, dt_s: Array, rate_hz: float) -> tuple[Array, Array]:
    """Indices of the IMU samples whose interval ``(t - dt, t]`` holds a GNSS grid time k/rate,
    and those k. Local to each sample, so chunking does not change the result."""
    t = np.asarray(t_s, dtype=float)
    k_end = np.floor(t * rate_hz + 1e-6)
    k_start = np.floor((t - np.asarray(dt_s, dtype=float)) * rate_hz + 1e-6)
    idx = np.nonzero(k_end > k_start)[0]
    return idx, k_end[idx].astype(np.int64)


def _normal(seed: int, process: int, k: Array, width: int) -> Array:
    """Standard normal draws (len(k), width) that depend only on (seed, process, k)."""
    k = np.asarray(k, dtype=np.int64)
    out = np.empty((k.shape[0], width))
    if k.size == 0:
        return out
    blocks = np.floor_divide(k, _BLOCK)
    for b in np.unique(blocks):
        ss = np.random.SeedSequence(seed, spawn_key=(GNSS_KEY + process, int(b) & 0x7FFFFFFF))
        draw = np.random.default_rng(ss).standard_normal((_BLOCK, width))
        sel = blocks == b
        out[sel] = draw[k[sel] - b * _BLOCK]
    return out


def satellite_positions(t_s: Array, cfg: GnssConfig) -> Array:
    """ECEF positions (M, n_sat, 3) m of the virtual constellation at times ``t_s``."""
    t = np.asarray(t_s, dtype=float)[:, None]
    j = np.arange(cfg.n_sat)
    n_planes = 6
    plane = j % n_planes
    slot = j // n_planes
    per_plane = int(np.ceil(cfg.n_sat / n_planes))
    mean_motion = np.sqrt(ig.MU / cfg.orbit_radius_m**3)
    u = 2 * np.pi * slot / per_plane + 2 * np.pi * plane / (n_planes * per_plane) + mean_motion * t
    raan = 2 * np.pi * plane / n_planes - ig.OMEGA_IE * t
    inc = np.deg2rad(cfg.inclination_deg)
    xo = cfg.orbit_radius_m * np.cos(u)
    yo = cfg.orbit_radius_m * np.sin(u)
    return np.stack([xo * np.cos(raan) - yo * np.cos(inc) * np.sin(raan),
                     xo * np.sin(raan) + yo * np.cos(inc) * np.cos(raan),
                     yo * np.sin(inc) * np.ones_like(raan)], axis=-1)


def _ls_errors(t: Array, k: Array, r_e: Array, lat: Array, lon: Array, cfg: GnssConfig,
               seed: int) -> tuple[Array, Array, Array, Array]:
    """Position and velocity fix errors (M, 3) ECEF, satellites used (M,) and the position
    error covariance (M, 3, 3) ECEF m², "ls" model.

    The covariance is ``G diag(σ²) Gᵀ`` of the least-squares projection G: each satellite's
    ranging error is the sum of independent zero-mean terms (signal in space, ionosphere and
    troposphere scaled by their obliquity factors, code tracking), independent across
    satellites, so its variance is the sum of theirs. It is the spread over runs (seeds) at one
    epoch: within one run the biases are constant, so successive errors are correlated."""
    sat = satellite_positions(t, cfg)
    los = sat - r_e[:, None, :]
    u = los / np.linalg.norm(los, axis=-1, keepdims=True)          # receiver -> satellite
    C_e_n = np.swapaxes(ig.C_n_e(lat, lon), -1, -2)
    u_n = np.einsum("mij,msj->msi", C_e_n, u)
    el = np.arcsin(np.clip(-u_n[..., 2], -1.0, 1.0))
    vis = el >= np.deg2rad(cfg.mask_angle_deg)
    cos2 = np.cos(el) ** 2
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(GNSS_KEY,)))
    b = rng.standard_normal((3, cfg.n_sat))
    iono = 1.0 / np.sqrt(1 - 0.899 * cos2)  # obliquity factors
    tropo = 1.0 / np.sqrt(1 - 0.998 * cos2)
    bias = cfg.sis_sd_m * b[0] + cfg.iono_zenith_sd_m * b[1] * iono + cfg.tropo_zenith_sd_m * b[2] * tropo
    var_r = cfg.sis_sd_m**2 + (cfg.iono_zenith_sd_m * iono) ** 2 + (cfg.tropo_zenith_sd_m * tropo) ** 2 + cfg.code_sd_m**2
    eps_r = bias + cfg.code_sd_m * _normal(seed, 1, k, cfg.n_sat)
    eps_v = cfg.range_rate_sd_mps * _normal(seed, 2, k, cfg.n_sat)
    H = np.concatenate([-u, np.ones(u.shape[:-1] + (1,))], axis=-1)   # d rho / d [r, clock]
    W = vis.astype(float)
    HtW = np.swapaxes(H * W[..., None], -1, -2)
    n_vis = vis.sum(axis=1)
    if np.any(n_vis < 4):
        raise ValueError("virtual GNSS: fewer than 4 satellites above the mask at some epoch")
    G = np.linalg.inv(HtW @ H) @ HtW                                   # (M, 4, n_sat)
    d_r = np.einsum("mis,ms->mi", G, eps_r)[:, :3]
    d_v = np.einsum("mis,ms->mi", G, eps_v)[:, :3]
    cov_r = np.einsum("mis,ms,mjs->mij", G[:, :3], var_r, G[:, :3])
    return d_r, d_v, n_vis, cov_r


def virtual_gnss(
    t_s: Array, dt_s: Array, lat_rad: Array, lon_rad: Array, h_m: Array, v_n: Array,
    *, C_b_n: Array | None = None, config: GnssConfig | None = None, seed: int = 0,
) -> GnssFixes:
    """GNSS fixes of a measuring point from its truth on the IMU clock.

    Parameters
    ----------
    t_s, dt_s : (N,) s — IMU interval end times and lengths (stream-relative).
    lat_rad, lon_rad, h_m, v_n : truth of the frame the antenna is attached to, at ``t_s``:
        the IMU b_I (``lever_arm_bc_m`` None) or the platform b_c.
    C_b_n : (N, 3, 3) — attitude of that frame (needed only with a lever arm).
    """
    cfg = config or GnssConfig()
    t = np.asarray(t_s, dtype=float)
    idx, k = epoch_samples(t, dt_s, cfg.rate_hz)
    lat, lon, h = (np.asarray(a, dtype=float) for a in (lat_rad, lon_rad, h_m))
    C_ne = ig.C_n_e(lat, lon)
    r_e = ig.geodetic_to_ecef(lat, lon, h)
    v_e = np.einsum("kij,kj->ki", C_ne, np.asarray(v_n, dtype=float))
    if cfg.lever_arm_bc_m is not None:
        if C_b_n is None:
            raise ValueError("virtual GNSS: a lever arm needs the platform attitude C_b_n")
        l_b = np.asarray(cfg.lever_arm_bc_m)
        C_b_e = C_ne @ np.asarray(C_b_n)
        r_e = r_e + C_b_e @ l_b
        # velocity of the antenna: d/dt (C_b_e l_b) by central differences of the attitude
        # (second-order accurate on the IMU clock; one-sided at the ends)
        dCl = np.gradient(C_b_e @ l_b, t, axis=0) if len(t) > 1 else np.zeros_like(r_e)
        v_e = v_e + dCl
    r_k, v_k = r_e[idx], v_e[idx]
    C_n = C_ne[idx]
    if cfg.model == "ls":
        d_r, d_v, n_sat, cov_e = _ls_errors(t[idx], k, r_k, lat[idx], lon[idx], cfg, seed)
        # NED variances: diagonal of C_e_n cov C_n_e (at the true position: the rotation to the
        # fix's own NED axes differs by < 1e-6 rad for metre-level errors)
        pos_var_n = np.einsum("mji,mjk,mki->mi", C_n, cov_e, C_n)
    else:
        d_r = np.einsum("kij,kj->ki", C_n, _normal(seed, 3, k, 3) * np.asarray(cfg.pos_sd_m))
        d_v = np.einsum("kij,kj->ki", C_n, _normal(seed, 4, k, 3) * np.asarray(cfg.vel_sd_mps))
        n_sat = np.zeros(len(idx), dtype=int)
        pos_var_n = np.broadcast_to(np.square(np.asarray(cfg.pos_sd_m)), (len(idx), 3)).copy()
    r_fix, v_fix = r_k + d_r, v_k + d_v
    flat, flon, fh = ig.ecef_to_geodetic(r_fix)
    fv_n = np.einsum("kji,kj->ki", ig.C_n_e(flat, flon), v_fix)
    return GnssFixes(k=k, idx=idx, t_valid_s=t[idx], t_avail_s=t[idx] + cfg.latency_s,
                     r_e=r_fix, v_e=v_fix, lat_rad=flat, lon_rad=flon, h_m=fh, v_n=fv_n,
                     n_sat=np.asarray(n_sat), pos_var_n=pos_var_n)


def gnss_from_chunk(chunk: Any, config: GnssConfig | None = None, seed: int = 0) -> GnssFixes:
    """Fixes for an :class:`~agisim_replay.records.ImuChunk`: of the IMU point, or of an
    antenna on the airframe when ``config.lever_arm_bc_m`` is set."""
    cfg = config or GnssConfig()
    pose = chunk.imu if cfg.lever_arm_bc_m is None else chunk.platform
    return virtual_gnss(chunk.t_s, chunk.dt_s, pose.lat_rad, pose.lon_rad, pose.h_m, pose.v_n,
                        C_b_n=pose.C_b_n, config=cfg, seed=seed)


EXTRA_KEYS = ("gnss_valid", "gnss_t_valid_s", "gnss_lat_rad", "gnss_lon_rad", "gnss_h_m",
              "gnss_v_n", "gnss_n_sat", "gnss_pos_var_n")


class GnssStream:
    """Virtual GNSS over a chunk stream, for ``ImuChunk.extra`` (what a sink with a GNSS
    message reads). A fix is delivered on the first IMU sample whose ``t_s`` reaches its
    availability time ``t_valid + latency``; fixes that become available after a chunk's end
    are carried into the next chunk, so the delivered stream does not depend on chunking.
    (With a lever arm, the antenna velocity at a chunk's first and last sample uses a
    one-sided difference of the attitude: error ~ dt·|d/dt(ω × l)|.)
    """

    def __init__(self, config: GnssConfig | None = None, seed: int = 0) -> None:
        self.config = config or GnssConfig()
        self.seed = seed
        self._pending: list[tuple[float, tuple[Any, ...]]] = []

    def extra(self, chunk: Any) -> dict[str, Array]:
        """Per-sample columns (NaN/0/False where no fix is delivered); keys ``EXTRA_KEYS``:
        gnss_valid (bool), gnss_t_valid_s, gnss_lat_rad, gnss_lon_rad, gnss_h_m,
        gnss_v_n (N, 3) m/s, gnss_n_sat, gnss_pos_var_n (N, 3) m² (north, east, down
        variances of the fix error, :class:`GnssFixes`)."""
        fx = gnss_from_chunk(chunk, self.config, self.seed)
        for i in range(len(fx.idx)):
            self._pending.append((float(fx.t_avail_s[i]), (
                fx.t_valid_s[i], fx.lat_rad[i], fx.lon_rad[i], fx.h_m[i], fx.v_n[i],
                fx.n_sat[i], fx.pos_var_n[i])))
        t = np.asarray(chunk.t_s, dtype=float)
        n = len(t)
        out: dict[str, Array] = {
            "gnss_valid": np.zeros(n, dtype=bool),
            "gnss_t_valid_s": np.full(n, np.nan),
            "gnss_lat_rad": np.full(n, np.nan),
            "gnss_lon_rad": np.full(n, np.nan),
            "gnss_h_m": np.full(n, np.nan),
            "gnss_v_n": np.full((n, 3), np.nan),
            "gnss_n_sat": np.zeros(n, dtype=np.int16),
            "gnss_pos_var_n": np.full((n, 3), np.nan),
        }
        keep: list[tuple[float, tuple[Any, ...]]] = []
        for t_avail, rec in self._pending:
            at = int(np.searchsorted(t, t_avail - 1e-9))
            if at >= n:
                keep.append((t_avail, rec))
                continue
            out["gnss_valid"][at] = True
            (out["gnss_t_valid_s"][at], out["gnss_lat_rad"][at], out["gnss_lon_rad"][at],
             out["gnss_h_m"][at], out["gnss_v_n"][at], out["gnss_n_sat"][at],
             out["gnss_pos_var_n"][at]) = rec
        self._pending = keep
        return out


def gnss_extra(chunk: Any, config: GnssConfig | None = None, seed: int = 0) -> dict[str, Array]:
    """Per-IMU-sample GNSS columns for one chunk (see :class:`GnssStream`; fixes available
    only after the chunk's end are dropped — use a ``GnssStream`` across chunks)."""
    return GnssStream(config, seed).extra(chunk)
