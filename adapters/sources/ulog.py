"""PX4 ULog (``.ulg``) as a platform truth source (pyulog).

What is taken from where:

* attitude: ``vehicle_attitude`` ``q`` (w, x, y, z; FRD body -> NED).
* position and velocity: ``vehicle_local_position`` x/y/z and vx/vy/vz (NED, m and m/s) from
  its reference ``ref_lat``/``ref_lon`` (deg) and ``ref_alt`` (m AMSL), per sample (a reference
  change is followed). The height is made ellipsoidal by the median ``alt_ellipsoid - alt`` of
  ``vehicle_global_position`` (or ``vehicle_gps_position``) where logged, else AMSL is used.
* validity: samples with ``xy_valid``, ``z_valid``, ``v_xy_valid``, ``v_z_valid`` all set are
  used; invalid stretches inside the log become gaps (split segments). When no sample has valid
  horizontal data but the vertical is valid (e.g. a vehicle on the ground without GPS aiding),
  the documented fallback holds the vehicle horizontally still (v_xy = 0) at the reference, or
  at the median ``vehicle_gps_position`` fix when the reference is not valid, with a warning
  (an :class:`InputError` with ``strict``). Without any valid vertical data it is an error.
  A reference that is not valid (``xy_global``/``z_global`` = 0) is replaced in the same way.

Gimbal (``--gimbal source``): ``gimbal_device_attitude_status`` q (yaw relative to north or to
the nose per ``device_flags``, as the MAVLink message), converted to joint angles.

Time: the topics' ``timestamp_sample`` where logged (the IMU sample the estimate belongs to),
else ``timestamp`` (µs). SITL logs carry absolute Unix µs: then ``t0_ns`` is the log's start
time and ``t_s`` counts from it. Logs on the boot clock take ``t0_ns`` from
``vehicle_gps_position`` ``time_utc_usec`` (3D fix) as the UTC time of boot, else 0, with
``t_s`` = boot seconds.
"""

from __future__ import annotations

import contextlib
import io
import struct
from typing import Any

import numpy as np

from agisim_replay.errors import InputError, SourceError

from . import _logcommon as lc

_TOPICS = ["vehicle_attitude", "vehicle_local_position", "vehicle_global_position",
           "vehicle_gps_position", "sensor_combined", "gimbal_device_attitude_status"]
_ABSOLUTE_US = 1e15  #: µs timestamps above this (2001-09) are Unix time, not boot time


def _cut_offset(path: str) -> int | None:
    """Offset of a message that the end of the file cuts short, or None (walks the headers)."""
    with open(path, "rb") as fh:
        data = fh.read()
    size, ofs = len(data), 16
    unpack = struct.Struct("<HB").unpack_from
    while ofs + 3 <= size:
        n, _ = unpack(data, ofs)
        if ofs + 3 + n > size:
            return ofs
        ofs += 3 + n
    return ofs if ofs < size else None


class UlogSource(lc.LogSource):
    """PX4 ULog replay (see the module docstring for what comes from where)."""

    FORMAT = "ulog"
    OWN: dict[str, Any] = {}

    def __init__(self, spec: str, options: dict[str, Any]) -> None:
        super().__init__(spec, options)
        self.path = spec.split("?", 1)[0]
        self.name = self.path
        self.opts = lc.parse_options(options, self.OWN)
        if self.opts.truth == "sim":
            raise SourceError(f"{self.name}: truth=sim is not available for ULog (PX4 logs carry no "
                              "simulator truth topic); use truth=nav")
        lc.check_file(self.path, "PX4 ULog")
        try:
            from pyulog import ULog
        except ImportError as err:  # pragma: no cover
            raise SourceError("reading .ulg files needs pyulog (pip install pyulog)") from err
        noise = io.StringIO()
        try:
            with contextlib.redirect_stderr(noise), contextlib.redirect_stdout(noise):
                self.ulog = ULog(self.path, _TOPICS)
        except Exception as err:  # pyulog raises anything on garbage
            raise SourceError(f"{self.path}: not a readable PX4 ULog ({lc.one_line(err)})") from err
        self.params: dict[str, float] = {k: float(v) for k, v in self.ulog.initial_parameters.items()
                                         if isinstance(v, int | float)}
        self.topics = {d.name: d.data for d in self.ulog.data_list if d.multi_id == 0}
        self._set_clock()
        self.nav = self._nav()
        cut = _cut_offset(self.path)
        if self.ulog.file_corruption or cut is not None:
            where = f" at byte {cut}" if cut is not None else ""
            lc.log.warning("%s: the log is corrupt or cut%s; replaying what was read (up to t=%.3f s)",
                           self.name, where, float(self.nav.att.t_s[-1]))

    # -- parsing
    def _set_clock(self) -> None:
        start = int(self.ulog.start_timestamp)
        self.zero_us = 0
        self.t0_ns = 0
        if start > _ABSOLUTE_US:
            self.zero_us = start
            self.t0_ns = start * 1000
            return
        gps = self.topics.get("vehicle_gps_position")
        if gps is not None and "time_utc_usec" in gps and "fix_type" in gps:
            ok = (gps["fix_type"] >= 3) & (gps["time_utc_usec"] > _ABSOLUTE_US)
            if np.any(ok):
                d = gps["time_utc_usec"][ok].astype(np.int64) - gps["timestamp"][ok].astype(np.int64)
                self.t0_ns = int(np.median(d)) * 1000

    def _t(self, data: dict[str, np.ndarray]) -> np.ndarray:
        ts = data["timestamp_sample"] if "timestamp_sample" in data else data["timestamp"]
        ts = np.where(ts > 0, ts, data["timestamp"]).astype(np.int64)
        return (ts - self.zero_us) / 1e6

    def _geoid_offset(self, notes: list[str]) -> float:
        g = self.topics.get("vehicle_global_position")
        if g is not None and "alt_ellipsoid" in g:
            ok = np.isfinite(g["alt_ellipsoid"]) & np.isfinite(g["alt"])
            if np.any(ok):
                dh = float(np.median(g["alt_ellipsoid"][ok] - g["alt"][ok]))
                notes.append(f"height: AMSL + {dh:.2f} m (vehicle_global_position alt_ellipsoid - alt)")
                return dh
        p = self.topics.get("vehicle_gps_position")
        if p is not None:
            if "altitude_ellipsoid_m" in p:
                d = p["altitude_ellipsoid_m"] - p["altitude_msl_m"]
            elif "alt_ellipsoid" in p:
                d = (p["alt_ellipsoid"].astype(float) - p["alt"].astype(float)) / 1e3
            else:
                d = np.zeros(0)
            sel = (p["fix_type"] >= 3) if "fix_type" in p else np.ones(len(d), bool)
            if np.any(sel) and len(d):
                dh = float(np.median(d[sel]))
                notes.append(f"height: AMSL + {dh:.2f} m (vehicle_gps_position)")
                return dh
        notes.append("height: AMSL used as ellipsoidal (no ellipsoid height logged)")
        return 0.0

    def _gps_anchor(self) -> tuple[float, float, float] | None:
        """Median GPS fix (lat deg, lon deg, alt m AMSL) or None."""
        p = self.topics.get("vehicle_gps_position")
        if p is None:
            return None
        if "latitude_deg" in p:
            lat, lon, alt = p["latitude_deg"], p["longitude_deg"], p["altitude_msl_m"]
        else:
            lat, lon, alt = p["lat"] / 1e7, p["lon"] / 1e7, p["alt"] / 1e3
        sel = (p["fix_type"] >= 3) if "fix_type" in p else np.ones(len(lat), bool)
        if not np.any(sel):
            return None
        return float(np.median(lat[sel])), float(np.median(lon[sel])), float(np.median(alt[sel]))

    def _nav(self) -> lc.NavLog:
        from agisim_replay.core import earth
        from agisim_replay.core.rotation import quat_to_dcm

        notes: list[str] = []
        va = self.topics.get("vehicle_attitude")
        lc.require(va is not None and "q[0]" in va and len(va["timestamp"]) > 1,
                   f"{self.name}: no attitude (vehicle_attitude q) in the log")
        assert va is not None
        q = np.column_stack([va[f"q[{i}]"] for i in range(4)]).astype(float)
        okq = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
        att = lc.Stream("vehicle_attitude", self._t(va)[okq], np.asarray(quat_to_dcm(q[okq])))
        notes.append("attitude: vehicle_attitude q")

        lp = self.topics.get("vehicle_local_position")
        lc.require(lp is not None and len(lp["timestamp"]) > 1,
                   f"{self.name}: no position (vehicle_local_position) in the log")
        assert lp is not None
        t = self._t(lp)
        n = len(t)

        def flag(name: str) -> np.ndarray:
            return lp[name].astype(bool) if name in lp else np.ones(n, bool)

        xy_ok = flag("xy_valid") & flag("v_xy_valid")
        z_ok = flag("z_valid") & flag("v_z_valid")
        x, y, z = (lp[k].astype(float) for k in ("x", "y", "z"))
        vx, vy, vz = (lp[k].astype(float) for k in ("vx", "vy", "vz"))
        ref_lat = lp["ref_lat"].astype(float) if "ref_lat" in lp else np.full(n, np.nan)
        ref_lon = lp["ref_lon"].astype(float) if "ref_lon" in lp else np.full(n, np.nan)
        ref_alt = lp["ref_alt"].astype(float) if "ref_alt" in lp else np.full(n, np.nan)
        ref_xy_ok = flag("xy_global") & np.isfinite(ref_lat) & np.isfinite(ref_lon)
        ref_z_ok = flag("z_global") & np.isfinite(ref_alt)

        if np.any(xy_ok & z_ok):
            use = xy_ok & z_ok
            if not np.all(use):
                notes.append(f"position: {int(np.sum(~use))} of {n} vehicle_local_position samples "
                             "flagged invalid were dropped (gaps inside the log split it)")
        elif np.any(z_ok):
            msg = (f"{self.name}: vehicle_local_position has no valid horizontal position/velocity "
                   "(xy_valid/v_xy_valid = 0)")
            if self.opts.strict:
                raise InputError(msg + " (strict)")
            lc.log.warning("%s: holding the vehicle horizontally still (v_xy = 0) at its reference", msg)
            notes.append("position: horizontal invalid -> held still at the reference (fallback)")
            use = z_ok
            x, y, vx, vy = (np.zeros(n) for _ in range(4))
        else:
            raise SourceError(f"{self.name}: vehicle_local_position has no valid position "
                              "(xy_valid and z_valid are 0 throughout)")

        anchor = self._gps_anchor()
        if not np.any(ref_xy_ok[use] & ref_z_ok[use]):
            msg = f"{self.name}: vehicle_local_position has no valid reference (xy_global/z_global = 0)"
            if anchor is None:
                raise SourceError(msg + " and there is no GPS fix to anchor it")
            if self.opts.strict:
                raise InputError(msg + " (strict)")
            lc.log.warning("%s: anchoring it at the median GPS fix %.7f, %.7f, %.1f m",
                           msg, *anchor)
            notes.append("reference: median vehicle_gps_position fix (local reference invalid)")
            ref_lat[:], ref_lon[:], ref_alt[:] = anchor
            ref_xy_ok[:] = ref_z_ok[:] = True
            # keep z relative to its start so the height sits at the GPS altitude
            zz = z[use]
            z = z - (zz[0] if len(zz) else 0.0)
        use &= ref_xy_ok & ref_z_ok
        dh = self._geoid_offset(notes)
        lat0, lon0 = np.radians(ref_lat[use]), np.radians(ref_lon[use])
        r0 = earth.geodetic_to_ecef(lat0, lon0, ref_alt[use] + dh)
        Cne = earth.C_n_e(lat0, lon0)
        ned = np.column_stack([x[use], y[use], z[use]])
        lat, lon, h = earth.ecef_to_geodetic(r0 + np.einsum("nij,nj->ni", Cne, ned))
        pos = lc.Stream("vehicle_local_position", t[use], np.column_stack([lat, lon, h]))
        vel = lc.Stream("vehicle_local_position", t[use], np.column_stack([vx[use], vy[use], vz[use]]))
        notes.append("position/velocity: vehicle_local_position from its reference")
        gim = None
        gd = self.topics.get("gimbal_device_attitude_status")
        if gd is not None and "q[0]" in gd and len(gd["timestamp"]) > 1:
            qg = np.column_stack([gd[f"q[{i}]"] for i in range(4)]).astype(float)
            ok = np.all(np.isfinite(qg), axis=1) & (np.linalg.norm(qg, axis=1) > 0.5)
            flags = gd["device_flags"] if "device_flags" in gd else np.zeros(len(qg), int)
            tg = self._t(gd)[ok]
            o = np.argsort(tg, kind="stable")
            gim = lc.gimbal_device_to_joint("gimbal_device_attitude_status", tg[o], qg[ok][o],
                                            np.asarray(flags)[ok][o], att)
            notes.append("gimbal: gimbal_device_attitude_status q")
        return lc.NavLog(self.name, self.t0_ns, pos, vel, att, gim, notes)

    # -- for compare
    def recorded_imus(self) -> list[lc.RecordedImu]:
        """``sensor_combined`` gyro/accel: averages over the sensor interval (no extra low-pass),
        placed at the middle of their integration interval."""
        sc = self.topics.get("sensor_combined")
        if sc is None or len(sc["timestamp"]) < 2:
            return []
        # the values are averages over the sensor's integration interval (``*_integral_dt``,
        # µs, ending at the time stamp): they belong to the interval's middle
        t_end = self._t(sc)
        gdt = sc["gyro_integral_dt"].astype(float) / 1e6 if "gyro_integral_dt" in sc else np.zeros(len(t_end))
        adt = (sc["accelerometer_integral_dt"].astype(float) / 1e6 if "accelerometer_integral_dt" in sc
               else np.zeros(len(t_end)))
        t = t_end - 0.5 * np.where(gdt < 0.1, gdt, 0.0)
        order = np.argsort(t, kind="stable")
        gyr = np.column_stack([sc[f"gyro_rad[{i}]"] for i in range(3)]).astype(float)
        acc = np.column_stack([sc[f"accelerometer_m_s2[{i}]"] for i in range(3)]).astype(float)
        rel = sc.get("accelerometer_timestamp_relative")
        if rel is not None:
            rel = rel.astype(np.int64)
            ok = np.abs(rel) < 1_000_000  # INT32_MAX marks "no accel sample"
            ta = t_end + np.where(ok, rel, 0) / 1e6 - 0.5 * np.where(adt < 0.1, adt, 0.0)
            o = np.argsort(ta, kind="stable")
            acc = lc.interp_linear(ta[o], acc[o], t)
        keep = order[np.r_[True, np.diff(t[order]) > 0]]
        off = np.array([self.params.get(f"EKF2_IMU_POS_{a}", 0.0) for a in "XYZ"], dtype=float)
        return [lc.RecordedImu("sensor_combined", t[keep], gyr[keep], acc[keep], None, None, off)]

    def parameters(self) -> dict[str, float]:
        return dict(self.params)
