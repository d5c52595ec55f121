"""Records that travel between stages: platform states, IMU chunks, run information.

Shapes: N samples; vectors ``(N, 3)``, DCMs ``(N, 3, 3)``. Frames and units are in the
field names (see the package docstring). Interval quantities are labelled by the interval's
end time ``t_s``; ``t_s`` is float64 seconds relative to the integer epoch ``t0_ns``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from functools import cached_property
from typing import Any

import numpy as np

Array = np.ndarray


@dataclass(frozen=True)
class PlatformState:
    """Kinematic state of a rigid frame (platform b_c, or any gimbal frame) at instants ``t_s``.

    All resolved in ECEF (e) except body rates, which are resolved in the frame itself.

    t_s        (N,)      s, relative to the stream epoch
    r_e        (N, 3)    m, position of the frame origin in ECEF
    v_e        (N, 3)    m/s, velocity w.r.t. the earth, resolved in e (v_eb_e)
    a_e        (N, 3)    m/s², d/dt v_eb_e (earth-frame derivative)
    C_b_e      (N, 3, 3) DCM frame -> ECEF
    omega_eb_b (N, 3)    rad/s, angular rate w.r.t. the earth, resolved in the frame
    alpha_eb_b (N, 3)    rad/s², d/dt omega_eb_b
    geodetic             the same pose in geodetic form, when the source computed the state from
                         it (:class:`GeodeticPose`); None otherwise. Stages that need the NED
                         pose take it from here instead of converting r_e, v_e, C_b_e back.
    """

    t_s: Array
    r_e: Array
    v_e: Array
    a_e: Array
    C_b_e: Array
    omega_eb_b: Array
    alpha_eb_b: Array
    geodetic: GeodeticPose | None = None

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def take(self, idx: Any) -> PlatformState:
        """Rows ``idx`` of every field (a slice, an index array or a boolean mask)."""
        geo = None if self.geodetic is None else GeodeticPose(*(x[idx] for x in self.geodetic.as_tuple()))
        return PlatformState(self.t_s[idx], self.r_e[idx], self.v_e[idx], self.a_e[idx], self.C_b_e[idx],
                             self.omega_eb_b[idx], self.alpha_eb_b[idx], geo)


@dataclass(frozen=True)
class GeodeticPose:
    """A frame's pose in geodetic form: lat_rad, lon_rad (N,) rad, h_m (N,) m (ellipsoidal),
    v_n (N, 3) m/s, the velocity w.r.t. the earth resolved in NED, C_b_n (N, 3, 3) body -> NED."""

    lat_rad: Array
    lon_rad: Array
    h_m: Array
    v_n: Array
    C_b_n: Array

    def as_tuple(self) -> tuple[Array, Array, Array, Array, Array]:
        return self.lat_rad, self.lon_rad, self.h_m, self.v_n, self.C_b_n


@dataclass(frozen=True)
class GimbalAngles:
    """Gimbal joint angles and their time derivatives, columns (pan, tilt, roll).

    theta_rad (N, 3) rad; theta_dot (N, 3) rad/s; theta_ddot (N, 3) rad/s².
    """

    theta_rad: Array
    theta_dot: Array
    theta_ddot: Array

    @staticmethod
    def zeros(n: int) -> GimbalAngles:
        z = np.zeros((n, 3))
        return GimbalAngles(z, z.copy(), z.copy())

    def take(self, idx: Any) -> GimbalAngles:
        return GimbalAngles(self.theta_rad[idx], self.theta_dot[idx], self.theta_ddot[idx])


@dataclass(frozen=True)
class ImuSignals:
    """Interval-average specific force and angular rate of b_I w.r.t. i, resolved in b_I,
    and the increments over each interval.

    f_ibI_bI (N, 3) m/s²; omega_ibI_bI (N, 3) rad/s; dv_ibI_bI (N, 3) m/s; dtheta_ibI_bI (N, 3) rad.
    """

    f_ibI_bI: Array
    omega_ibI_bI: Array
    dv_ibI_bI: Array
    dtheta_ibI_bI: Array


@dataclass(frozen=True)
class PoseTruth:
    """Geodetic pose of a frame at interval end times.

    lat_rad, lon_rad, h_m (N,) — WGS84 geodetic, ellipsoidal height;
    v_n (N, 3) m/s NED velocity w.r.t. the earth; C_b_n (N, 3, 3) DCM frame -> NED;
    rpy_rad (N, 3) Groves Euler angles roll, pitch, yaw (C_b_n = Rz(yaw) Ry(pitch) Rx(roll)).
    """

    lat_rad: Array
    lon_rad: Array
    h_m: Array
    v_n: Array
    C_b_n: Array
    rpy_rad: Array


@dataclass(frozen=True)
class ImuChunk:
    """One chunk of simulated IMU output with the ground truth that travels beside it.

    t0_ns      int        stream epoch (ns since the Unix epoch when the source knows it, else 0)
    t_s        (N,)       s, interval end times relative to t0_ns
    dt_s       (N,)       s, interval lengths
    meas       ImuSignals simulated (with IMU errors)
    true       ImuSignals error-free
    imu        PoseTruth  IMU body frame b_I truth
    platform   PoseTruth  platform body frame b_c truth
    gimbal_rad (N, 3)     pan, tilt, roll joint angles (rad)
    segment    int        index of the clean segment of the source this chunk belongs to
    extra      dict       optional named (N, ...) arrays (e.g. virtual GNSS, commanded angles)
    name       str        the IMU instance these samples are of ("" when the run does not say;
                          a run with several IMUs gives each chunk its instance's name)
    """

    t0_ns: int
    t_s: Array
    dt_s: Array
    meas: ImuSignals
    true: ImuSignals
    imu: PoseTruth
    platform: PoseTruth
    gimbal_rad: Array
    segment: int = 0
    extra: dict[str, Array] = field(default_factory=dict)
    name: str = ""

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def take(self, idx: Any) -> ImuChunk:
        """Rows ``idx`` (slice, index array or mask) of every per-sample array."""

        def sub(rec: Any) -> Any:
            return replace(rec, **{f.name: getattr(rec, f.name)[idx] for f in fields(rec)})

        return ImuChunk(
            t0_ns=self.t0_ns,
            t_s=self.t_s[idx],
            dt_s=self.dt_s[idx],
            meas=sub(self.meas),
            true=sub(self.true),
            imu=sub(self.imu),
            platform=sub(self.platform),
            gimbal_rad=self.gimbal_rad[idx],
            segment=self.segment,
            extra={k: v[idx] for k, v in self.extra.items()},
            name=self.name,
        )

    def time_ns(self) -> Array:
        """Absolute interval end times as int64 ns (t0_ns + round(t_s * 1e9))."""
        return np.int64(self.t0_ns) + np.round(self.t_s * 1e9).astype(np.int64)


def concat_chunks(chunks: list[ImuChunk]) -> ImuChunk:
    """Concatenate chunks of one run (same epoch) into one chunk (tests, small runs)."""
    if not chunks:
        raise ValueError("no chunks to concatenate")
    first = chunks[0]

    def cat(get: Any) -> Any:
        return np.concatenate([get(c) for c in chunks], axis=0)

    def rec(name: str) -> Any:
        proto = getattr(first, name)
        return replace(
            proto,
            **{f.name: cat(lambda c, n=f.name: getattr(getattr(c, name), n)) for f in fields(proto)},
        )

    return ImuChunk(
        t0_ns=first.t0_ns,
        t_s=cat(lambda c: c.t_s),
        dt_s=cat(lambda c: c.dt_s),
        meas=rec("meas"),
        true=rec("true"),
        imu=rec("imu"),
        platform=rec("platform"),
        gimbal_rad=cat(lambda c: c.gimbal_rad),
        segment=first.segment,
        extra={k: cat(lambda c, k=k: c.extra[k]) for k in first.extra},
        name=first.name,
    )


@dataclass(frozen=True)
class GimbalGeometry:
    """Static gimbal geometry (DESIGN §3). Lever arms in m, resolved in the named frame.

    l_gPgT_gP: pan origin -> tilt origin, in g_P; l_gTgR_gT: tilt -> roll origin, in g_T;
    l_gRbI_gR: roll origin -> IMU origin, in g_R; C_bI_gR: IMU mounting rotation (b_I -> g_R);
    l_bcgP_bc: platform origin -> pan origin, in b_c (zero by default: g_P shares b_c's origin).
    """

    l_bcgP_bc: Array = field(default_factory=lambda: np.zeros(3))
    l_gPgT_gP: Array = field(default_factory=lambda: np.array([0.0, 0.0, 0.1]))
    l_gTgR_gT: Array = field(default_factory=lambda: np.array([0.1, 0.0, 0.0]))
    l_gRbI_gR: Array = field(default_factory=lambda: np.zeros(3))
    C_bI_gR: Array = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        for name in ("l_bcgP_bc", "l_gPgT_gP", "l_gTgR_gT", "l_gRbI_gR"):
            v = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (3,)).copy()
            if not np.all(np.isfinite(v)):
                raise ValueError(f"gimbal lever arm {name} must be finite, got {v}")
            object.__setattr__(self, name, v)
        C = np.asarray(self.C_bI_gR, dtype=float)
        if C.shape != (3, 3) or not np.allclose(C @ C.T, np.eye(3), atol=1e-9):
            raise ValueError("gimbal C_bI_gR must be a 3x3 rotation matrix")
        object.__setattr__(self, "C_bI_gR", np.ascontiguousarray(C))

    @cached_property
    def levers(self) -> Array:
        """The four lever arms (4, 3) m in chain order: b_c->g_P, g_P->g_T, g_T->g_R, g_R->b_I."""
        return np.array([self.l_bcgP_bc, self.l_gPgT_gP, self.l_gTgR_gT, self.l_gRbI_gR])

    @cached_property
    def has_mounting(self) -> bool:
        """Whether the last link moves anything (else b_I == g_R: identity mounting at the roll origin)."""
        return bool(self.l_gRbI_gR.any() or (self.C_bI_gR != np.eye(3)).any())


@dataclass
class RunInfo:
    """What a sink learns when it opens: static facts of the run.

    t0_ns: stream epoch; imu_rate_hz; geometry: gimbal geometry;
    config: the full effective configuration (plain dict, TOML-able); seed;
    source: {"name": ..., "sha256": ... (files)}; noise: per-sample standard deviations of
    the white noise of f (m/s²) and omega (rad/s), (3,) each, for covariances;
    version: tool version; extra_fields: the ``ImuChunk.extra`` arrays every chunk of this run
    carries, name -> width (1 for (N,), 3 for (N, 3)), e.g. the virtual GNSS columns.
    imu_name: the IMU instance this output carries (its first, when it carries several), and
    imu: its description (name, mount "gimbal" | "body", preset, seed, stream, rate_hz, ...);
    imus: the run info of every instance this output carries, in order, when it carries more
    than one (an MCAP file with the autopilot's and the payload's IMU), else empty;
    lead_in_s: seconds of held first state at the start of the stream (``--lead-in``);
    report: what the run learns as it goes (JSON-able), updated in place after every chunk, so
    complete when the sinks close (e.g. "gimbal": the stabilise loop's samples at each limit).
    """

    t0_ns: int
    imu_rate_hz: float
    geometry: GimbalGeometry
    config: dict[str, Any]
    seed: int
    source: dict[str, Any]
    noise_f_sd: Array
    noise_omega_sd: Array
    version: str
    extra_fields: dict[str, int] = field(default_factory=dict)
    imu_name: str = ""
    imu: dict[str, Any] = field(default_factory=dict)
    imus: list[RunInfo] = field(default_factory=list)
    lead_in_s: float = 0.0
    report: dict[str, Any] = field(default_factory=dict)
