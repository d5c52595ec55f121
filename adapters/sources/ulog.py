"""PX4 ULog (``.ulg``) as a platform truth source (pyulog).

What is taken from where:

* attitude: ``vehicle_attitude`` ``q`` (w, x, y, z; FRD body -> NED).
* position and velocity: ``vehicle_local_position`` x/y/z and vx/vy/vz (NED, m and m/s) from
  its reference ``ref_lat``/``ref_lon`` (deg) and ``ref_alt`` (m AMSL). The height is made
  ellipsoidal by the median ``alt_ellipsoid - alt`` of ``vehicle_global_position`` (or
  ``vehicle_gps_position``) where logged, else AMSL is used.
* validity: samples with ``xy_valid``, ``z_valid``, ``v_xy_valid``, ``v_z_valid`` all set are
  used; invalid stretches inside the log become gaps (split segments). When no sample has valid
  horizontal data but the vertical is valid (e.g. a vehicle on the ground without GPS aiding),
  the documented fallback holds the vehicle horizontally still (v_xy = 0) at its first
  reference, with a warning (an :class:`InputError` with ``strict``). Without any valid
  vertical data it is an error.
* reference: samples whose reference is not valid (``xy_global``/``z_global`` = 0 or NaN) take
  the nearest valid one — the first valid for those before it (local positions are consistent
  within a reference). Without any valid reference: option ``origin``, else the median
  ``vehicle_gps_position`` fix, else 0°N 0°E 0 m, with a warning (an error with ``strict``).
* resets: ``vehicle_attitude.quat_reset_counter``/``delta_q_reset``, the local position's
  ``{xy,z,vxy,vz}_reset_counter`` with their deltas, and reference changes are the estimator's
  own records of its jumps; :func:`._logcommon.repair` removes them (and detects the rest with
  the ``sensor_combined`` gyro). ``estimator_status`` of the primary estimator feeds the
  plausibility gate.
* ``truth="sim"`` (PX4 SITL): ``vehicle_attitude_groundtruth`` and
  ``vehicle_local_position_groundtruth`` (its reference, else the one that puts it on
  ``vehicle_global_position_groundtruth``); nothing is repaired (a simulator has no estimator).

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
import math
import struct
from typing import Any

import numpy as np

from agisim_replay.errors import InputError, SourceError

from . import _logcommon as lc
from . import sniff
from ._columns import Columns

_TOPICS = ["vehicle_attitude", "vehicle_local_position", "vehicle_global_position",
           "vehicle_gps_position", "sensor_combined", "gimbal_device_attitude_status", "estimator_status",
           "vehicle_attitude_groundtruth", "vehicle_local_position_groundtruth",
           "vehicle_global_position_groundtruth", "estimator_selector_status",
           "actuator_motors", "esc_status"]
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
        lc.check_file(self.path, "PX4 ULog")
        sniff.expect(self.path, "ulog")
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
        self.topics = {d.name: Columns(self.path, d.name, d.data) for d in self.ulog.data_list if d.multi_id == 0}
        self._set_clock()
        self.nav = self._nav()
        mav_type = self.params.get("MAV_TYPE")
        self.nav.airframe = lc.mav_type_airframe(None if mav_type is None else int(mav_type))
        self.nav.airframe_how = "" if mav_type is None else f"MAV_TYPE {int(mav_type)}"
        self.repair_nav()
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
        notes: list[str] = []
        if self.opts.truth == "sim":
            return self._sim_nav(notes)
        va = self.topics.get("vehicle_attitude")
        lc.require(va is not None and "q[0]" in va and len(va["timestamp"]) > 1,
                   f"{self.name}: no attitude (vehicle_attitude q) in the log")
        assert va is not None
        att = self._attitude("vehicle_attitude", va)
        notes.append("attitude: vehicle_attitude q")
        resets = self._attitude_resets(va, att)
        lp = self.topics.get("vehicle_local_position")
        lc.require(lp is not None and len(lp["timestamp"]) > 1,
                   f"{self.name}: no position (vehicle_local_position) in the log")
        assert lp is not None
        pos, vel, more = self._local_position("vehicle_local_position", lp, notes, records=True)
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
        return lc.NavLog(self.name, self.t0_ns, pos, vel, att, gim, notes, resets + more)

    def _sim_nav(self, notes: list[str]) -> lc.NavLog:
        """``truth=sim``: PX4 SITL's ground-truth topics (the simulator's state)."""
        va = self.topics.get("vehicle_attitude_groundtruth")
        lp = self.topics.get("vehicle_local_position_groundtruth")
        if va is None or lp is None or "q[0]" not in va or len(va["timestamp"]) < 2 or len(lp["timestamp"]) < 2:
            raise SourceError(f"{self.name}: truth=sim needs the SITL ground-truth topics "
                              "vehicle_attitude_groundtruth and vehicle_local_position_groundtruth; not in this log")
        att = self._attitude("vehicle_attitude_groundtruth", va)
        gp = self.topics.get("vehicle_global_position_groundtruth")
        pos, vel, _ = self._local_position("vehicle_local_position_groundtruth", lp, notes, records=False, global_pos=gp)
        notes += ["attitude: vehicle_attitude_groundtruth q",
                  "position/velocity: vehicle_local_position_groundtruth" +
                  (" (reference from vehicle_global_position_groundtruth)" if gp is not None else "")]
        return lc.NavLog(self.name, self.t0_ns, pos, vel, att, None, notes)

    def _attitude(self, name: str, va: dict[str, np.ndarray]) -> lc.Stream:
        from agisim_replay.core.rotation import quat_to_dcm

        q = np.column_stack([va[f"q[{i}]"] for i in range(4)]).astype(float)
        okq = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
        self._att_ok = okq
        return lc.Stream(name, self._t(va)[okq], np.asarray(quat_to_dcm(q[okq])))

    def _attitude_resets(self, va: dict[str, np.ndarray], att: lc.Stream) -> list[lc.Reset]:
        """``quat_reset_counter`` changes with their ``delta_q_reset`` (q_after = dq ⊗ q_before,
        PX4 EKF2's ``_state_reset_status.quat_change``)."""
        from agisim_replay.core.rotation import dcm_to_euler, dcm_to_rotvec, quat_to_dcm

        if "quat_reset_counter" not in va or "delta_q_reset[0]" not in va:
            return []
        okq = self._att_ok
        rc = va["quat_reset_counter"][okq].astype(np.int64)
        dq = np.column_stack([va[f"delta_q_reset[{i}]"] for i in range(4)]).astype(float)[okq]
        out = []
        for k in np.flatnonzero(np.diff(rc) != 0) + 1:
            if not (np.all(np.isfinite(dq[k])) and abs(np.linalg.norm(dq[k]) - 1.0) < 1e-3):
                continue  # no usable delta: the detector judges this one
            C = np.asarray(quat_to_dcm(dq[k]))
            ang = math.degrees(float(np.linalg.norm(dcm_to_rotvec(C))))
            yaw = math.degrees(float(dcm_to_euler(C)[2]))
            what = f"yaw reset of {yaw:+.1f}°" if abs(abs(yaw) - ang) < 0.05 * max(ang, 1e-9) else f"attitude reset of {ang:.1f}°"
            out.append(lc.Reset("att", float(att.t_s[k]), C, what,
                                f"vehicle_attitude.quat_reset_counter {rc[k - 1]} -> {rc[k]}"))
        return out

    def _local_position(self, name: str, lp: dict[str, np.ndarray], notes: list[str], records: bool,
                        global_pos: dict[str, np.ndarray] | None = None) -> tuple[lc.Stream, lc.Stream, list[lc.Reset]]:
        """Position and velocity of a ``vehicle_local_position`` topic from its reference.

        Validity flags as in the module docstring. The reference (``ref_lat/ref_lon/ref_alt``
        with ``xy_global``/``z_global``) of samples before it becomes valid is the first valid
        one (and after it stops being valid, the last one): local positions are consistent
        within a reference. A log without any valid reference takes ``origin`` (the user's),
        else the median GPS fix, else 0°N 0°E 0 m with a warning. ``records``: the estimator's
        reset records (``{xy,z,vxy,vz}_reset_counter`` with ``delta_*``) and reference changes
        are returned as :class:`~._logcommon.Reset` records.
        """
        from agisim_replay.core import earth
        from agisim_replay.core.resets import ned_to_geodetic_delta

        t = self._t(lp)
        n = len(t)

        def flag(key: str) -> np.ndarray:
            return lp[key].astype(bool) if key in lp else np.ones(n, bool)

        xy_ok = flag("xy_valid") & flag("v_xy_valid")
        z_ok = flag("z_valid") & flag("v_z_valid")
        x, y, z = (lp[k].astype(float) for k in ("x", "y", "z"))
        vx, vy, vz = (lp[k].astype(float) for k in ("vx", "vy", "vz"))
        held = False
        if np.any(xy_ok & z_ok):
            use = xy_ok & z_ok
            if not np.all(use):
                notes.append(f"position: {int(np.sum(~use))} of {n} {name} samples "
                             "flagged invalid were dropped (gaps inside the log split it)")
        elif np.any(z_ok):
            msg = f"{self.name}: {name} has no valid horizontal position/velocity (xy_valid/v_xy_valid = 0)"
            if self.opts.strict:
                raise InputError(msg + " (strict)")
            lc.log.warning("%s: holding the vehicle horizontally still (v_xy = 0) at its reference", msg)
            notes.append("position: horizontal invalid -> held still at the reference (fallback)")
            use = z_ok
            held = True
            x, y, vx, vy = (np.zeros(n) for _ in range(4))
        else:
            raise SourceError(f"{self.name}: {name} has no valid position "
                              "(xy_valid and z_valid are 0 throughout)")

        ref = self._reference(lp, use, notes, name, global_pos)
        if ref is None:  # no reference at all: keep z relative to its start at the anchor's height
            zz = z[use]
            z = z - (zz[0] if len(zz) else 0.0)
            ref_lat, ref_lon, ref_alt = (np.full(n, v) for v in self._anchor(name, notes))
        else:
            ref_lat, ref_lon, ref_alt = ref
        if held:  # horizontally still: at the first reference, wherever it moves later
            first = int(np.flatnonzero(use)[0])
            ref_lat, ref_lon = np.full(n, ref_lat[first]), np.full(n, ref_lon[first])
        dh = self._geoid_offset(notes)
        idx = np.flatnonzero(use)
        lat0, lon0 = np.radians(ref_lat[idx]), np.radians(ref_lon[idx])
        r0 = earth.geodetic_to_ecef(lat0, lon0, ref_alt[idx] + dh)
        Cne = earth.C_n_e(lat0, lon0)
        ned = np.column_stack([x[idx], y[idx], z[idx]])
        lat, lon, h = earth.ecef_to_geodetic(r0 + np.einsum("nij,nj->ni", Cne, ned))
        llh = np.column_stack([lat, lon, h])
        tu = t[idx]
        pos = lc.Stream(name, tu, llh)
        vel = lc.Stream(name, tu, np.column_stack([vx[idx], vy[idx], vz[idx]]))
        resets: list[lc.Reset] = []
        if not records or len(idx) < 2:
            return pos, vel, resets

        def changes(key: str) -> np.ndarray:
            if key not in lp:
                return np.zeros(0, dtype=np.int64)
            c = lp[key][idx].astype(np.int64)
            return np.flatnonzero(np.diff(c) != 0) + 1

        def col(key: str) -> np.ndarray:
            return lp[key][idx].astype(float) if key in lp else np.zeros(len(idx))

        def counter_words(key: str, k: int) -> str:
            c = lp[key][idx]
            return f"{name}.{key} {int(c[k - 1])} -> {int(c[k])}"

        if not held:
            for k in changes("xy_reset_counter"):
                d_n = np.array([col("delta_xy[0]")[k], col("delta_xy[1]")[k], 0.0])
                if np.all(np.isfinite(d_n)) and np.any(d_n != 0):
                    resets.append(lc.Reset("pos", float(tu[k]), ned_to_geodetic_delta(llh[k], d_n),
                                           f"horizontal position reset of {float(np.hypot(d_n[0], d_n[1])):.2f} m",
                                           counter_words("xy_reset_counter", k)))
            for k in changes("vxy_reset_counter"):
                d_v = np.array([col("delta_vxy[0]")[k], col("delta_vxy[1]")[k], 0.0])
                if np.all(np.isfinite(d_v)) and np.any(d_v != 0):
                    resets.append(lc.Reset("vel", float(tu[k]), d_v,
                                           f"horizontal velocity reset of {float(np.hypot(d_v[0], d_v[1])):.2f} m/s",
                                           counter_words("vxy_reset_counter", k)))
        for k in changes("z_reset_counter"):
            dz = col("delta_z")[k]
            if np.isfinite(dz) and dz != 0:
                resets.append(lc.Reset("pos", float(tu[k]), np.array([0.0, 0.0, -dz]),
                                       f"height reset of {-dz:+.2f} m", counter_words("z_reset_counter", k)))
        for k in changes("vz_reset_counter"):
            dvz = col("delta_vz")[k]
            if np.isfinite(dvz) and dvz != 0:
                resets.append(lc.Reset("vel", float(tu[k]), np.array([0.0, 0.0, dvz]),
                                       f"vertical velocity reset of {dvz:+.2f} m/s", counter_words("vz_reset_counter", k)))
        # a new reference moves the absolute position of the same local position
        moved = np.flatnonzero(np.any(np.diff(np.column_stack([ref_lat[idx], ref_lon[idx], ref_alt[idx]]), axis=0) != 0,
                                      axis=1)) + 1
        for k in moved:
            r_old = earth.geodetic_to_ecef(np.radians([ref_lat[idx][k - 1]]), np.radians([ref_lon[idx][k - 1]]),
                                           [ref_alt[idx][k - 1] + dh])
            C_old = earth.C_n_e(np.radians([ref_lat[idx][k - 1]]), np.radians([ref_lon[idx][k - 1]]))
            la, lo, hh = earth.ecef_to_geodetic(r_old + C_old[0] @ ned[k])
            d = llh[k] - np.array([la[0], lo[0], hh[0]])
            d[1] = (d[1] + np.pi) % (2 * np.pi) - np.pi
            moved_deg = [ref_lat[idx][k] - ref_lat[idx][k - 1], ref_lon[idx][k] - ref_lon[idx][k - 1]]
            resets.append(lc.Reset("pos", float(tu[k]), d,
                                   f"reference change of {math.hypot(*moved_deg):.6g}° "
                                   f"and {ref_alt[idx][k] - ref_alt[idx][k - 1]:+.1f} m",
                                   f"{name}.ref_lat/ref_lon/ref_alt"))
        return pos, vel, resets

    def _reference(self, lp: dict[str, np.ndarray], use: np.ndarray, notes: list[str], name: str,
                   global_pos: dict[str, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Per-sample reference (lat deg, lon deg, alt m), invalid stretches filled from the nearest
        valid one (the first valid for the samples before it); None when none is valid."""
        n = len(use)
        ref_lat = lp["ref_lat"].astype(float) if "ref_lat" in lp else np.full(n, np.nan)
        ref_lon = lp["ref_lon"].astype(float) if "ref_lon" in lp else np.full(n, np.nan)
        ref_alt = lp["ref_alt"].astype(float) if "ref_alt" in lp else np.full(n, np.nan)
        xy_g = lp["xy_global"].astype(bool) if "xy_global" in lp else np.ones(n, bool)
        z_g = lp["z_global"].astype(bool) if "z_global" in lp else np.ones(n, bool)
        ok = xy_g & z_g & np.isfinite(ref_lat) & np.isfinite(ref_lon) & np.isfinite(ref_alt)
        if not np.any(ok) and global_pos is not None and "lat" in global_pos:
            # ground truth of old PX4 SITL: the local topic carries no reference; the global one
            # at the first local sample gives it
            g_lat, g_lon, g_alt = (global_pos[k].astype(float) for k in ("lat", "lon", "alt"))
            tg = self._t(global_pos)
            t = self._t(lp)
            i0 = int(np.flatnonzero(use)[0])
            ned0 = np.array([float(lp[k][i0]) for k in ("x", "y", "z")])
            lat1, lon1, alt1 = (float(np.interp(t[i0], tg, v)) for v in (g_lat, g_lon, g_alt))
            from agisim_replay.core import earth

            r = earth.geodetic_to_ecef([math.radians(lat1)], [math.radians(lon1)], [alt1])
            C = earth.C_n_e([math.radians(lat1)], [math.radians(lon1)])[0]
            la, lo, hh = earth.ecef_to_geodetic(r - C @ ned0)
            return (np.full(n, math.degrees(la[0])), np.full(n, math.degrees(lo[0])), np.full(n, hh[0]))
        if not np.any(ok):
            return None
        if self.opts.origin is not None:
            lc.log.warning("%s: %s has its own reference; --origin is not used", self.name, name)
        i = np.flatnonzero(ok)
        j = np.clip(np.searchsorted(i, np.arange(n), side="right") - 1, 0, len(i) - 1)
        fill = np.where(np.arange(n) < i[0], i[0], i[j])
        late = int(np.sum(~ok & use))
        if late:
            notes.append(f"reference: {late} {name} samples without a valid reference take the nearest valid one "
                         f"(first valid at t={self._t(lp)[i[0]]:.3f} s)")
        return ref_lat[fill], ref_lon[fill], ref_alt[fill]

    def _anchor(self, name: str, notes: list[str]) -> tuple[float, float, float]:
        """Where a log without any valid reference is placed: ``origin``, else the median GPS
        fix (a warning; an error with ``strict``), else as :func:`~._logcommon.local_origin`."""
        anchor = self._gps_anchor() if self.opts.origin is None else None
        if anchor is None:
            return lc.local_origin(self.name, f"{name} (xy_global/z_global = 0, no GPS fix)", self.opts, notes)
        msg = f"{self.name}: {name} has no valid reference (xy_global/z_global = 0)"
        if self.opts.strict:
            raise InputError(msg + " (strict; give --origin LAT,LON,ALT)")
        lc.log.warning("%s: anchoring it at the median GPS fix %.7f, %.7f, %.1f m", msg, *anchor)
        notes.append("reference: median vehicle_gps_position fix (local reference invalid)")
        return anchor

    def status_stretches(self) -> list[lc.Implausible]:
        """``estimator_status`` of the estimator that flies (``estimator_selector_status``
        primary instance where logged, else instance 0): solution flags and filter faults."""
        if self.opts.truth == "sim":
            return []
        inst = {d.multi_id: d.data for d in self.ulog.data_list if d.name == "estimator_status"}
        if not inst:
            return []
        sel = self.topics.get("estimator_selector_status")
        out: list[lc.Implausible] = []
        for k, es in sorted(inst.items()):
            if "solution_status_flags" not in es:
                continue
            t = self._t(es)
            mine = np.full(len(t), k == 0)
            if sel is not None and "primary_instance" in sel and len(sel["timestamp"]):
                ts = self._t(sel)
                j = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1)
                mine = sel["primary_instance"][j].astype(int) == k
            found = lc.status_from_flags(t, np.where(mine, es["solution_status_flags"], 1),
                                         np.where(mine, es["filter_fault_flags"], 0) if "filter_fault_flags" in es else None,
                                         f"estimator_status[{k}]")
            out += found
        return out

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

    def motor_signal(self) -> Any:
        """Motor outputs for the vibration model: ``esc_status`` RPM (rev/s) where the ESCs report
        it, else ``actuator_motors`` control[] (0..1 thrust commands, NaN = unused motor); None
        without either (older logs: ``actuator_outputs`` does not say which outputs are motors)."""
        es = self.topics.get("esc_status")
        if es is not None and "esc_count" in es and len(es["timestamp"]) > 1:
            n = int(np.max(es["esc_count"]))
            cols = [f"esc[{i}].esc_rpm" for i in range(n)]
            if n > 0 and all(c in es for c in cols):
                rpm = np.column_stack([es[c] for c in cols]).astype(float)
                if np.any(rpm > 0):
                    return lc.motor_signal_from(self._t(es), rpm / 60.0, None, "rev_s", "esc_status RPM",
                                                [f"esc[{i}]" for i in range(n)])
        am = self.topics.get("actuator_motors")
        if am is not None and len(am["timestamp"]) > 1:
            cols = [k for k in sorted((k for k in am if k.startswith("control[")), key=lambda k: int(k[8:-1]))
                    if np.any(np.isfinite(am[k]))]
            if cols:
                u = np.column_stack([am[c] for c in cols]).astype(float)
                return lc.motor_signal_from(self._t(am), np.nan_to_num(u, nan=0.0), None, "throttle",
                                            "actuator_motors", cols)
        return None

    def parameters(self) -> dict[str, float]:
        return dict(self.params)
