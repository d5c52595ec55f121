"""CSV platform truth: ``t_s, lat_rad, lon_rad, h_m, vn_mps, ve_mps, vd_mps, roll_rad,
pitch_rad, yaw_rad`` and optionally ``pan_rad, tilt_rad, groll_rad`` (for ``--gimbal source``);
``_deg`` variants of every angle column are accepted. Heights are ellipsoidal.

Rows are fitted by the core resampler (exactly through every row by default; ``smoothing``
in Hz low-passes the velocity). Missing columns, NaNs, non-monotonic time or a gap longer
than ``max_gap_s`` are errors naming the row.

The exact fit passes through every row's position *and* velocity, so rows whose positions do not
follow their velocities (positions rounded in the file, from another sensor, velocities in another
frame or unit) make its acceleration swing between the rows: a position off by e over a step dt
forces about 5.8·e/dt² (the quintic's peak, :func:`row_mismatch_mps2`). Where that exceeds
MAX_ROW_SWING_MPS2 the file is an input error naming the row, and saying that ``smoothing``
(acceleration from the velocity) reads such rows. Lat/lon rounded to 1e-8 rad (6 cm) at 50 Hz
otherwise replay as a specific force of up to 735 m/s².
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ...core import earth
from ...core.resample import find_breaks, fit_trajectory
from ...core.rotation import euler_to_dcm, mv
from ...errors import InputError, UsageError
from ...plugins import Segment, TruthSource

REQUIRED = ("t_s", "lat", "lon", "h_m", "vn_mps", "ve_mps", "vd_mps", "roll", "pitch", "yaw")
ANGLES = {"lat", "lon", "roll", "pitch", "yaw", "pan", "tilt", "groll"}
GIMBAL = ("pan", "tilt", "groll")


#: Largest acceleration swing (m/s²) between rows that the exact fit may make up for rows whose
#: position and velocity disagree: 0.1 m/s² is ten times a tactical-grade accelerometer's bias
#: (1 mg), so the truth error stays below what the simulated sensor errors add; a consistent
#: file's own swing is its trapezoid-versus-Hermite error, O(dt³·jerk) (1e-6 m/s² on a 50 Hz
#: synthetic turn)
MAX_ROW_SWING_MPS2 = 0.1
#: peak of the second derivative of the quintic blend 10s³ − 15s⁴ + 6s⁵ that carries a position
#: offset across a step with the end velocities and accelerations held: max |p''| = 10/√3 ≈ 5.77
_QUINTIC_PEAK = 10.0 / math.sqrt(3.0)


def row_mismatch_mps2(t_s: np.ndarray, r_e: np.ndarray, v_e: np.ndarray, a_e: np.ndarray) -> np.ndarray:
    """The acceleration swing (m/s², per step) that the exact fit makes between consecutive rows
    at ``t_s`` (N,) with ECEF positions, velocities and accelerations (N, 3): the position step's
    disagreement with the integral of the Hermite cubic of the velocity, e = Δr − dt·(v0 + v1)/2
    − dt²·(a0 − a1)/12, times 5.77/dt² (N-1,)."""
    dt = np.diff(t_s)[:, None]
    e = np.diff(r_e, axis=0) - dt * (v_e[1:] + v_e[:-1]) / 2.0 - dt ** 2 * (a_e[:-1] - a_e[1:]) / 12.0
    return _QUINTIC_PEAK * np.linalg.norm(e, axis=1) / dt[:, 0] ** 2


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file (for provenance)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class CsvTruthSource(TruthSource):
    """A CSV of platform truth rows (see the module docstring)."""

    def __init__(self, spec: str, options: dict[str, Any]) -> None:
        super().__init__(spec, options)
        self.path = Path(spec)
        self.max_gap_s = float(options.get("max_gap_s", 1.0))
        sm = options.get("smoothing")
        self.smoothing_hz = None if sm is None else float(sm)
        if self.smoothing_hz is not None and not (math.isfinite(self.smoothing_hz) and self.smoothing_hz > 0):
            raise UsageError(f"smoothing must be a positive frequency in Hz, got {sm!r}")
        if not self.path.is_file():
            raise InputError(f"truth file {spec} not found")

    def describe(self) -> dict[str, Any]:
        return {"name": self.path.name, "path": str(self.path), "sha256": sha256_file(self.path)}

    def _read(self) -> tuple[dict[str, np.ndarray], bool]:
        try:
            with open(self.path, encoding="utf-8") as fh:
                header = fh.readline().strip()
                if not header:
                    raise InputError(f"{self.path}: empty file (expected a header row)")
                names = [h.strip() for h in header.split(",")]
                try:
                    data = np.loadtxt(fh, delimiter=",", ndmin=2, dtype=float)
                except ValueError as err:
                    raise InputError(f"{self.path}: unreadable row ({err})") from err
        except UnicodeDecodeError as err:
            raise InputError(f"{self.path}: not a text CSV file") from err
        if data.size == 0:
            raise InputError(f"{self.path}: no data rows")
        if data.shape[1] != len(names):
            raise InputError(f"{self.path}: {data.shape[1]} values per row but {len(names)} header columns")
        cols: dict[str, np.ndarray] = {}
        for i, name in enumerate(names):
            base = name
            for suf, scale in (("_rad", 1.0), ("_deg", math.pi / 180.0)):
                if name.endswith(suf) and name[: -len(suf)] in ANGLES:
                    base = name[: -len(suf)]
                    cols[base] = data[:, i] * scale
                    break
            else:
                cols[base] = data[:, i]
        missing = [c for c in REQUIRED if c not in cols]
        if missing:
            want = [c if c in ("t_s", "h_m") or c.endswith("_mps") else c + "_rad" for c in missing]
            raise InputError(f"{self.path}: missing column(s) {', '.join(want)}")
        has_gimbal = all(g in cols for g in GIMBAL)
        used = list(REQUIRED) + (list(GIMBAL) if has_gimbal else [])
        for c in used:
            bad = np.flatnonzero(~np.isfinite(cols[c]))
            if bad.size:
                raise InputError(f"{self.path}: column {c} is not a finite number at data row {int(bad[0]) + 1}")
        bad = np.flatnonzero(np.abs(cols["lat"]) > 0.5 * math.pi)
        if bad.size:
            raise InputError(f"{self.path}: latitude beyond ±90° at data row {int(bad[0]) + 1} "
                             f"({math.degrees(float(cols['lat'][bad[0]])):.6g}°)")
        return cols, has_gimbal

    def segments(self) -> Iterator[Segment]:
        cols, has_gimbal = self._read()
        t = cols["t_s"]
        for idx, kind, dt in find_breaks(t, self.max_gap_s):
            what = f"a gap of {dt:.3f} s (> max_gap_s {self.max_gap_s:g})" if kind == "gap" else "time that does not increase"
            raise InputError(f"{self.path}: {what} at data row {idx + 1} (t_s = {t[idx]:.6f})")
        rpy = np.stack([cols["roll"], cols["pitch"], cols["yaw"]], -1)
        v_n = np.stack([cols["vn_mps"], cols["ve_mps"], cols["vd_mps"]], -1)
        gim = np.stack([cols[g] for g in GIMBAL], -1) if has_gimbal else None
        traj = fit_trajectory(t, cols["lat"], cols["lon"], cols["h_m"], v_n, euler_to_dcm(rpy),
                              gimbal_rad=gim, smoothing_hz=self.smoothing_hz)
        if self.smoothing_hz is None and len(t) >= 3:
            self._check_rows(t, cols, v_n, traj)
        yield Segment(0, iter([traj]), self.path.name)

    def _check_rows(self, t: np.ndarray, cols: dict[str, np.ndarray], v_n: np.ndarray, traj: Any) -> None:
        """InputError where the exact fit's acceleration swings by more than MAX_ROW_SWING_MPS2
        between two rows (their position and velocity disagree; module docstring)."""
        r_e = earth.geodetic_to_ecef(cols["lat"], cols["lon"], cols["h_m"])
        v_e = mv(earth.C_n_e(cols["lat"], cols["lon"]), v_n)
        swing = row_mismatch_mps2(t, r_e, v_e, traj.state(t).a_e)
        k = int(np.argmax(swing))
        if swing[k] > MAX_ROW_SWING_MPS2:
            n_bad = int(np.sum(swing > MAX_ROW_SWING_MPS2))
            raise InputError(
                f"{self.path}: the rows' positions do not follow their velocities (from data row {k + 1} to "
                f"{k + 2}, t_s = {t[k]:.6f}: the exact fit would swing the acceleration by {swing[k]:.3g} m/s²; "
                f"{n_bad} of {len(swing)} steps above {MAX_ROW_SWING_MPS2:g}); rounded positions or velocities "
                "of another frame or unit? smoothing=HZ (--smoothing) takes the acceleration from the velocity")
