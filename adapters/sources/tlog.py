"""MAVLink telemetry logs (``.tlog``) as a platform truth source (pymavlink).

A ``.tlog`` is a sequence of [8-byte big-endian µs Unix time of reception][MAVLink 1 or 2
packet]. What is taken from where (``truth="nav"``, the default):

* position and velocity: ``GLOBAL_POSITION_INT`` lat/lon (1e-7 deg), alt (mm AMSL),
  vx/vy/vz (cm/s, NED). The height is made ellipsoidal with the median ``alt_ellipsoid - alt``
  of ``GPS_RAW_INT`` (a MAVLink 2 extension, 3D fix or better) where the log has it; without
  it AMSL is used as ellipsoidal height (noted in ``describe()``; the geoid undulation, at
  most ~100 m, changes gravity by < 3e-4 m/s²).
* attitude: ``ATTITUDE_QUATERNION`` (q1..q4 = w, x, y, z, body -> NED) when logged, else
  ``ATTITUDE`` roll/pitch/yaw (rad). ArduPilot's attitude is of the vehicle frame; the
  ``AHRS_TRIM_X/Y`` parameters (from ``PARAM_VALUE``) rotate it to the IMU board as for .bin.
* gimbal (``--gimbal source``): ``GIMBAL_DEVICE_ATTITUDE_STATUS`` q (yaw earth- or
  heading-relative per its flags) or ``MOUNT_STATUS`` pointing_b/a/c (roll, pitch, yaw in cdeg;
  roll/pitch horizon-relative, yaw relative to the nose), converted to joint angles.
* ``truth="sim"`` (SITL): ``SIMSTATE`` roll/pitch/yaw and lat/lng; SIMSTATE has no height or
  velocity, so those stay ``GLOBAL_POSITION_INT``'s (noted in ``describe()``).
* no global position (every ``GLOBAL_POSITION_INT`` at 0, 0: no GPS): ``LOCAL_POSITION_NED``
  from option ``origin``, else from 0°N 0°E 0 m with a warning.
* resets: MAVLink carries no reset records; :func:`._logcommon.repair` detects heading jumps
  with the ``ATTITUDE`` body rates and position steps with the velocity. ``EKF_STATUS_REPORT``
  feeds the plausibility gate.

Timestamps: the autopilot's own messages carry ``time_boot_ms`` (``time_usec`` for RAW_IMU);
its samples are evenly spaced on the autopilot's clock, which is also the physical time of
the vehicle's dynamics (in SITL the simulation time), while the tlog's reception times add
link jitter, out-of-order arrivals and clock drift. So boot-stamped messages keep their
boot-clock spacing (sorted into boot-clock order), shifted per boot epoch onto the tlog clock
by the smallest reception-minus-boot offset of the epoch's first 30 s (a reboot starts a new
epoch). ``SIMSTATE`` and ``MOUNT_STATUS`` have no time field: each takes the boot-clock time of
the autopilot message written just before it in the file (for SIMSTATE the ``ATTITUDE``:
ArduPilot sends the two in the same burst) plus the reception time elapsed since. ``t0_ns`` is the
reception time of the tlog's first message; ``t_s`` counts from it.
Only messages of the vehicle's system id (the one that sends ``GLOBAL_POSITION_INT``) are
used.
"""

from __future__ import annotations

import contextlib
import io
import os
from typing import Any

import numpy as np

from agisim_replay.errors import SourceError

from . import _logcommon as lc
from . import sniff

GRAVITY_MSS = 9.80665  #: ArduPilot's GRAVITY_MSS, used by RAW_IMU/SCALED_IMU's mg

#: message type -> fields read (every message also records reception time and sysid)
_WANT: dict[str, tuple[str, ...]] = {
    "GLOBAL_POSITION_INT": ("time_boot_ms", "lat", "lon", "alt", "vx", "vy", "vz"),
    "GPS_RAW_INT": ("fix_type", "alt", "alt_ellipsoid"),
    "LOCAL_POSITION_NED": ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"),
    "EKF_STATUS_REPORT": ("flags",),
    "ATTITUDE": ("time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "ATTITUDE_QUATERNION": ("time_boot_ms", "q1", "q2", "q3", "q4"),
    "SIMSTATE": ("roll", "pitch", "yaw", "lat", "lng"),
    "MOUNT_STATUS": ("pointing_a", "pointing_b", "pointing_c"),
    "GIMBAL_DEVICE_ATTITUDE_STATUS": ("time_boot_ms", "q", "flags"),
    "RAW_IMU": ("time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro"),
    "SCALED_IMU": ("time_boot_ms", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro"),
    "SCALED_IMU2": ("time_boot_ms", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro"),
    "SCALED_IMU3": ("time_boot_ms", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro"),
    "HIGHRES_IMU": ("time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro"),
    "HEARTBEAT": ("autopilot", "type"),
    "SERVO_OUTPUT_RAW": ("time_usec", *(f"servo{i}_raw" for i in range(1, 17))),
}
#: messages whose time field is on the autopilot's boot clock, and its scale to seconds
_BOOT_FIELD = {
    "GLOBAL_POSITION_INT": ("time_boot_ms", 1e-3), "ATTITUDE": ("time_boot_ms", 1e-3),
    "LOCAL_POSITION_NED": ("time_boot_ms", 1e-3),
    "ATTITUDE_QUATERNION": ("time_boot_ms", 1e-3),
    "GIMBAL_DEVICE_ATTITUDE_STATUS": ("time_boot_ms", 1e-3),
    "RAW_IMU": ("time_usec", 1e-6), "SCALED_IMU": ("time_boot_ms", 1e-3),
    "SCALED_IMU2": ("time_boot_ms", 1e-3), "SCALED_IMU3": ("time_boot_ms", 1e-3),
    "HIGHRES_IMU": ("time_usec", 1e-6),
}


#: Reception times (s) of neighbouring messages within this of each other confirm each other
STAMP_CONFIRM_S = 1.0
#: Largest reception time (µs) kept: 2**62 µs is ~146 000 years, far beyond any clock
STAMP_MAX_US = float(2**62)


def repair_stamps_us(t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Reception times (µs, float (N,), file order) with damaged ones repaired.

    The 8-byte time stamps of a tlog are not covered by the MAVLink checksum, so a damaged
    byte there gives a whole message a wild time (up to 2**64 µs). A logger writes messages
    in reception order, so a time stamp is *confirmed* when a file neighbour is within
    :data:`STAMP_CONFIRM_S` of it (a real clock step persists and confirms itself); an
    unconfirmed one outside [previous confirmed - 1 s, next confirmed + 1 s] is damaged and
    takes the previous confirmed time (the next one at the start). Returns (times as int64
    µs, mask of usable ones — finite and within [0, 2**62] µs —, number repaired).
    """
    t = np.asarray(t_us, dtype=float).copy()
    n = len(t)
    tol = STAMP_CONFIRM_S * 1e6
    fixed = 0
    if n >= 2:
        near = np.abs(np.diff(t)) <= tol
        conf = np.r_[near, False] | np.r_[False, near]
        idx = np.arange(n)
        prev_i = np.maximum.accumulate(np.where(conf, idx, -1))  # last confirmed at or before k
        next_i = np.minimum.accumulate(np.where(conf, idx, n)[::-1])[::-1]  # first at or after k
        has_p, has_n = prev_i >= 0, next_i < n
        tp = np.where(has_p, t[np.clip(prev_i, 0, n - 1)], np.nan)
        tn = np.where(has_n, t[np.clip(next_i, 0, n - 1)], np.nan)
        with np.errstate(invalid="ignore"):
            bad = ~conf & (has_p | has_n) & ((has_p & ~(t >= tp - tol)) | (has_n & ~(t <= tn + tol)))
        t[bad] = np.where(has_p, tp, tn)[bad]
        fixed = int(np.sum(bad))
    ok = np.isfinite(t) & (t >= 0.0) & (t <= STAMP_MAX_US)
    return np.where(ok, t, 0.0).astype(np.int64), ok, fixed


class TlogFile:
    """All wanted messages of a tlog as arrays: ``msgs[type]`` -> dict of field arrays.

    Each table has ``_t_us`` (int64 reception time, µs Unix), ``_sys`` (source system id) and
    ``_seq`` (position of the message in the file).
    """

    def __init__(self, path: str) -> None:
        self.path = path
        self.size = lc.check_file(path, "MAVLink telemetry log")
        start = sniff.expect(path, "tlog")
        if start.start_missing:
            lc.log.warning("%s: the start of the file is missing: %s; reading from there", path, start.detail)
        try:
            from pymavlink import mavutil
        except ImportError as err:  # pragma: no cover
            raise SourceError("reading .tlog files needs pymavlink (pip install pymavlink)") from err
        # the MAVLink 2 dialect parses MAVLink 1 packets too and knows the extension fields;
        # pymavlink picks it from the environment: set it for this read only, then restore
        prev_env, prev_dialect = os.environ.get("MAVLINK20"), mavutil.current_dialect
        os.environ["MAVLINK20"] = "1"
        rows: dict[str, list[tuple[Any, ...]]] = {k: [] for k in _WANT}
        stamps: list[float] = []  # reception time (s) of every message, in file order
        self.params: dict[str, float] = {}
        self.n_messages = 0
        consumed = 0
        noise = io.StringIO()
        try:
            with contextlib.redirect_stderr(noise), contextlib.redirect_stdout(noise):
                conn = mavutil.mavlink_connection(path, dialect="ardupilotmega", robust_parsing=True)
                try:
                    conn.f.seek(start.offset)
                    while True:
                        msg = conn.recv_msg()
                        if msg is None:
                            break
                        typ = msg.get_type()
                        if typ == "BAD_DATA":
                            continue
                        self.n_messages += 1
                        stamps.append(msg._timestamp)
                        consumed = conn.f.tell()
                        want = _WANT.get(typ)
                        if want is not None:
                            rows[typ].append(
                                (msg.get_srcSystem(), self.n_messages) + tuple(getattr(msg, f, 0) for f in want)
                            )
                        elif typ == "PARAM_VALUE":
                            self.params[str(msg.param_id)] = float(msg.param_value)
                finally:
                    conn.close()
        except Exception as err:
            raise SourceError(f"{path}: not a readable MAVLink telemetry log ({lc.one_line(err)})") from err
        finally:
            if prev_env is None:
                os.environ.pop("MAVLINK20", None)
            else:
                os.environ["MAVLINK20"] = prev_env
            with contextlib.suppress(Exception):
                mavutil.set_dialect(prev_dialect)
        if self.n_messages == 0 or not any(rows[k] for k in ("HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE",
                                                              "ATTITUDE_QUATERNION")):
            raise SourceError(f"{path}: not a MAVLink telemetry log (no HEARTBEAT, position or attitude messages)")
        self.truncated_at = consumed if self.size - consumed > 0 else None
        t_us, ok, self.repaired_stamps = repair_stamps_us(np.round(np.asarray(stamps, dtype=float) * 1e6))
        if self.repaired_stamps:
            lc.log.warning("%s: %d reception time stamp(s) out of line with their neighbours (damaged bytes?) "
                           "replaced by the previous message's", path, self.repaired_stamps)
        if not np.all(ok):
            lc.log.warning("%s: %d message(s) without a usable reception time stamp dropped", path, int(np.sum(~ok)))
        self.msgs: dict[str, dict[str, np.ndarray]] = {}
        for typ, rr in rows.items():
            if not rr:
                continue
            cols = list(zip(*rr, strict=True))
            seq = np.asarray(cols[1], dtype=np.int64)
            keep = ok[seq - 1]
            if not np.any(keep):
                continue
            tab = {"_t_us": t_us[seq - 1][keep], "_sys": np.asarray(cols[0])[keep], "_seq": seq[keep]}
            for f, col in zip(_WANT[typ], cols[2:], strict=True):
                tab[f] = np.asarray(col, dtype=float)[keep]
            self.msgs[typ] = tab

    def count(self, typ: str) -> int:
        tab = self.msgs.get(typ)
        return 0 if tab is None else len(tab["_t_us"])


class TlogSource(lc.LogSource):
    """MAVLink ``.tlog`` replay (see the module docstring for what comes from where)."""

    FORMAT = "tlog"
    OWN: dict[str, Any] = {}

    def __init__(self, spec: str, options: dict[str, Any]) -> None:
        super().__init__(spec, options)
        self.path = spec.split("?", 1)[0]
        self.opts = lc.parse_options(options, self.OWN)
        self.tl = TlogFile(self.path)
        self.name = self.path
        self.params = self.tl.params
        self._select_vehicle()
        self._build_clock()
        self.nav = self._nav()
        self.nav.airframe = lc.mav_type_airframe(self.mav_type)
        self.nav.airframe_how = "" if self.mav_type is None else f"HEARTBEAT type {self.mav_type}"
        if self.nav.airframe == "fixed-wing" and lc.is_quadplane(self.params):
            self.nav.airframe, self.nav.airframe_how = "vtol", "Q_ENABLE 1"  # ArduPlane quadplane
        self.repair_nav()
        if self.tl.truncated_at is not None:
            lc.log.warning(
                "%s: no complete message after byte %d of %d (log cut?); replaying up to t=%.3f s",
                self.name, self.tl.truncated_at, self.tl.size, float(self.nav.att.t_s[-1]),
            )

    # -- parsing
    def _select_vehicle(self) -> None:
        gpi = self.tl.msgs.get("GLOBAL_POSITION_INT")
        lc.require(gpi is not None and len(gpi["_t_us"]) > 1,
                   f"{self.name}: no position (GLOBAL_POSITION_INT messages) in the log")
        assert gpi is not None
        ids, counts = np.unique(gpi["_sys"], return_counts=True)
        self.sysid = int(ids[np.argmax(counts)])
        for typ, tab in list(self.tl.msgs.items()):
            sel = tab["_sys"] == self.sysid
            self.tl.msgs[typ] = {k: v[sel] for k, v in tab.items()}
        hb = self.tl.msgs.get("HEARTBEAT")
        self.autopilot = int(np.bincount(hb["autopilot"].astype(int)).argmax()) if hb and len(hb["autopilot"]) else -1
        # the vehicle's own type: heartbeats of its system from an autopilot (not a gimbal's or a
        # companion's, MAV_AUTOPILOT_INVALID = 8)
        own = hb["type"][hb["autopilot"].astype(int) != 8].astype(int) if hb else np.zeros(0, int)
        self.mav_type: int | None = int(np.bincount(own).argmax()) if len(own) else None
        first = min(int(t["_t_us"][0]) for t in self.tl.msgs.values() if len(t["_t_us"]))
        self.t0_us = first
        self.t0_ns = first * 1000

    def _build_clock(self) -> None:
        """Map the autopilot's boot clock onto the tlog clock, per boot epoch.

        Messages can arrive out of order (links merged with different delays) and the boot
        clock drifts against the receiving computer's clock (SITL: ~0.5 % here), so: a boot
        epoch starts where the boot clock drops > 10 s below what that epoch has seen
        (reboot); within an epoch time is ``boot + off_k`` with ``off_k`` the smallest
        reception-minus-boot offset of the epoch's first 30 s; reception-stamped messages are
        moved onto the boot clock by :meth:`_rx_t`.
        """
        rx_l, boot_l, seq_l = [], [], []
        for typ, (fld, scale) in _BOOT_FIELD.items():
            tab = self.tl.msgs.get(typ)
            if tab is None or (typ == "RAW_IMU" and self.autopilot != 3):
                continue
            rx_l.append((tab["_t_us"] - self.t0_us) / 1e6)
            boot_l.append(tab[fld] * scale)
            seq_l.append(tab["_seq"])
        self._ep_start = np.array([-np.inf])
        self._ep_off = np.array([0.0])
        self._rx_c = np.zeros(0)
        self._seq_c = np.zeros(0, dtype=np.int64)
        self._t_c = np.zeros(0)
        if not rx_l:
            return
        rx = np.concatenate(rx_l)
        boot = np.concatenate(boot_l)
        seq = np.concatenate(seq_l)
        o = np.argsort(seq, kind="stable")  # file order (reception order)
        rx, boot, seq = rx[o], boot[o], seq[o]
        starts, i = [0], 0
        while True:
            seg_max = np.maximum.accumulate(boot[i:])
            drop = np.flatnonzero(boot[i + 1:] < seg_max[:-1] - 10.0)
            if len(drop) == 0:
                break
            i = i + 1 + int(drop[0])
            starts.append(i)
        bounds = list(zip(starts, starts[1:] + [len(rx)], strict=True))
        self._ep_start = np.array([rx[a] for a, _ in bounds])
        self._ep_start[0] = -np.inf
        offs = []
        for a, b in bounds:
            r, d = rx[a:b], (rx - boot)[a:b]
            offs.append(float(np.min(d[r <= r[0] + 30.0])))
        self._ep_off = np.asarray(offs)
        k = self._epoch_of(rx)
        self._rx_c = rx
        self._seq_c = seq
        self._t_c = boot + self._ep_off[k]

    def _epoch_of(self, rx: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self._ep_start, rx, side="right") - 1, 0, len(self._ep_off) - 1)

    def _boot_to_t(self, typ: str) -> np.ndarray:
        """Times (s since t0) of a boot-stamped message type (see :meth:`_build_clock`)."""
        tab = self.tl.msgs[typ]
        fld, scale = _BOOT_FIELD[typ]
        k = self._epoch_of((tab["_t_us"] - self.t0_us) / 1e6)
        return tab[fld] * scale + self._ep_off[k]

    def _rx_t(self, typ: str, partner: str | None = None) -> np.ndarray:
        """Times (s since t0) of a reception-stamped message type, moved onto the boot clock.

        Such a message is sent in the same telemetry burst as the boot-stamped message written
        just before it in the file — of type ``partner`` when given (ArduPilot sends SIMSTATE
        right after ATTITUDE; other streams' messages can come between), else of any type — so
        it takes that message's boot-clock time plus the reception time elapsed since: this
        removes the link delay, common to the burst, and places a stale, late-delivered burst
        at its own time.
        """
        tab = self.tl.msgs[typ]
        rx = (tab["_t_us"] - self.t0_us) / 1e6
        ref = self.tl.msgs.get(partner) if partner else None
        if partner and ref is not None and len(ref["_seq"]) and partner in _BOOT_FIELD:
            seq_r = ref["_seq"]
            t_r = self._boot_to_t(partner)
            rx_r = (ref["_t_us"] - self.t0_us) / 1e6
        elif len(self._rx_c):
            seq_r, t_r, rx_r = self._seq_c, self._t_c, self._rx_c
        else:
            return rx
        j = np.searchsorted(seq_r, tab["_seq"]) - 1
        jj = np.maximum(j, 0)
        return np.where(j >= 0, t_r[jj] + (rx - rx_r[jj]), t_r[0] - (rx_r[0] - rx))

    @staticmethod
    def _ordered(name: str, t: np.ndarray, v: np.ndarray) -> lc.Stream:
        """A stream in time order (out-of-order arrivals sorted, repeats dropped)."""
        o = np.argsort(t, kind="stable")
        o = o[np.r_[True, np.diff(t[o]) > 0]]
        return lc.Stream(name, t[o], v[o])

    def _trim(self) -> np.ndarray:
        tx = float(self.params.get("AHRS_TRIM_X", 0.0) or 0.0)
        ty = float(self.params.get("AHRS_TRIM_Y", 0.0) or 0.0)
        return lc.euler_deg_to_dcm(np.degrees([tx]), np.degrees([ty]), [0.0])[0]

    def _nav(self) -> lc.NavLog:
        m, notes = self.tl.msgs, []
        gpi = m["GLOBAL_POSITION_INT"]
        ok = (gpi["lat"] != 0) | (gpi["lon"] != 0)
        dh = self._geoid_offset(notes)
        if np.sum(ok) > 1:
            if self.opts.origin is not None:
                lc.log.warning("%s: GLOBAL_POSITION_INT is global; --origin is not used", self.name)
            tp = self._boot_to_t("GLOBAL_POSITION_INT")[ok]
            llh = np.column_stack([np.radians(gpi["lat"][ok] / 1e7), np.radians(gpi["lon"][ok] / 1e7),
                                   gpi["alt"][ok] / 1e3 + dh])
            pos = self._ordered("GLOBAL_POSITION_INT", tp, llh)
            vel = self._ordered("GLOBAL_POSITION_INT", tp, np.column_stack(
                [gpi["vx"][ok], gpi["vy"][ok], gpi["vz"][ok]]) / 100.0)
            notes.append("velocity: GLOBAL_POSITION_INT vx/vy/vz")
        else:
            pos, vel = self._local_nav(notes, dh)
        trim = self._trim()
        if self.opts.truth == "sim":
            ss = m.get("SIMSTATE")
            lc.require(ss is not None and len(ss["_t_us"]) > 1,
                       f"{self.name}: truth=sim needs SIMSTATE messages (a SITL log); none found")
            assert ss is not None
            ts = self._rx_t("SIMSTATE", partner="ATTITUDE")
            att = self._ordered("SIMSTATE", ts, lc.euler_deg_to_dcm(
                np.degrees(ss["roll"]), np.degrees(ss["pitch"]), np.degrees(ss["yaw"])))
            # horizontal position from SIMSTATE, height from GLOBAL_POSITION_INT
            sel = (ss["lat"] != 0) | (ss["lng"] != 0)
            h = np.interp(ts[sel], pos.t_s, pos.values[:, 2])
            pos = self._ordered("SIMSTATE", ts[sel], np.column_stack(
                [np.radians(ss["lat"][sel] / 1e7), np.radians(ss["lng"][sel] / 1e7), h]))
            notes += ["attitude: SIMSTATE (reception time)", "position: SIMSTATE lat/lng, "
                      "GLOBAL_POSITION_INT height; velocity: GLOBAL_POSITION_INT (SIMSTATE has none)"]
        elif self.tl.count("ATTITUDE_QUATERNION") > 1:
            from agisim_replay.core.rotation import quat_to_dcm

            aq = m["ATTITUDE_QUATERNION"]
            q = np.column_stack([aq["q1"], aq["q2"], aq["q3"], aq["q4"]])
            att = self._ordered("ATTITUDE_QUATERNION", self._boot_to_t("ATTITUDE_QUATERNION"),
                            np.asarray(quat_to_dcm(q)) @ trim)
            notes.append("attitude: ATTITUDE_QUATERNION with AHRS_TRIM")
        else:
            lc.require(self.tl.count("ATTITUDE") > 1,
                       f"{self.name}: no attitude (ATTITUDE or ATTITUDE_QUATERNION messages) in the log")
            a = m["ATTITUDE"]
            att = self._ordered("ATTITUDE", self._boot_to_t("ATTITUDE"), lc.euler_deg_to_dcm(
                np.degrees(a["roll"]), np.degrees(a["pitch"]), np.degrees(a["yaw"])) @ trim)
            notes.append("attitude: ATTITUDE with AHRS_TRIM")
        gim = self._gimbal(att)
        return lc.NavLog(self.name, self.t0_ns, pos, vel, att, gim, notes)

    def _local_nav(self, notes: list[str], dh: float) -> tuple[lc.Stream, lc.Stream]:
        """No global position (GLOBAL_POSITION_INT all at 0, 0): ``LOCAL_POSITION_NED`` from
        the ``origin`` option, else from 0°N 0°E 0 m with a warning (an error with ``strict``)."""
        lp = self.tl.msgs.get("LOCAL_POSITION_NED")
        lc.require(lp is not None and len(lp["_t_us"]) > 1,
                   f"{self.name}: no valid position (all GLOBAL_POSITION_INT at 0, 0, and no LOCAL_POSITION_NED)")
        assert lp is not None
        origin = lc.local_origin(self.name, "LOCAL_POSITION_NED", self.opts, notes)
        t = self._boot_to_t("LOCAL_POSITION_NED")
        llh = lc.local_to_geodetic(origin, np.column_stack([lp["x"], lp["y"], lp["z"]]), dh)
        notes.append("position/velocity: LOCAL_POSITION_NED from the origin (no global position)")
        return (self._ordered("LOCAL_POSITION_NED", t, llh),
                self._ordered("LOCAL_POSITION_NED", t, np.column_stack([lp["vx"], lp["vy"], lp["vz"]])))

    def _geoid_offset(self, notes: list[str]) -> float:
        g = self.tl.msgs.get("GPS_RAW_INT")
        if g is not None:
            sel = (g["fix_type"] >= 3) & (g["alt_ellipsoid"] != 0)
            if np.any(sel):
                dh = float(np.median(g["alt_ellipsoid"][sel] - g["alt"][sel])) / 1e3
                notes.append(f"height: AMSL + {dh:.2f} m (GPS_RAW_INT alt_ellipsoid - alt)")
                return dh
        notes.append("height: AMSL used as ellipsoidal (no GPS_RAW_INT alt_ellipsoid)")
        return 0.0

    def _gimbal(self, att: lc.Stream) -> lc.Stream | None:
        g = self.tl.msgs.get("GIMBAL_DEVICE_ATTITUDE_STATUS")
        if g is not None and len(g["_t_us"]) > 1:
            t = self._boot_to_t("GIMBAL_DEVICE_ATTITUDE_STATUS")
            j = lc.gimbal_device_to_joint("GIMBAL_DEVICE_ATTITUDE_STATUS", t, g["q"], g["flags"], att)
            return self._ordered(j.name, j.t_s, j.values)
        ms = self.tl.msgs.get("MOUNT_STATUS")
        if ms is not None and len(ms["_t_us"]) > 1:
            t = self._rx_t("MOUNT_STATUS")
            C = lc.euler_deg_to_dcm(ms["pointing_b"] / 100, ms["pointing_a"] / 100, ms["pointing_c"] / 100)
            j = lc.mount_to_joint("MOUNT_STATUS", t, C, True, att)
            return self._ordered(j.name, j.t_s, j.values)
        return None

    def status_stretches(self) -> list[lc.Implausible]:
        """``EKF_STATUS_REPORT`` flags (reception time moved onto the boot clock)."""
        e = self.tl.msgs.get("EKF_STATUS_REPORT")
        if e is None or len(e["_t_us"]) < 2 or self.opts.truth == "sim":
            return []
        t = self._rx_t("EKF_STATUS_REPORT")
        o = np.argsort(t, kind="stable")
        return lc.status_from_flags(t[o], e["flags"][o], None, "EKF_STATUS_REPORT")

    def detection_gyro(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``ATTITUDE`` rollspeed/pitchspeed/yawspeed: the AHRS's body rates, on the attitude's
        own instants (the telemetry IMU is a snapshot at a few Hz), turned into the IMU board
        axes of the attitude (``AHRS_TRIM``); the recorded IMU where ATTITUDE has none."""
        a = self.tl.msgs.get("ATTITUDE")
        if a is not None and len(a["_t_us"]) > 1 and np.any(a["rollspeed"] != 0) | np.any(a["yawspeed"] != 0):
            w_v = np.column_stack([a["rollspeed"], a["pitchspeed"], a["yawspeed"]])
            st = self._ordered("ATTITUDE", self._boot_to_t("ATTITUDE"), w_v @ self._trim())
            return st.t_s, st.values
        return super().detection_gyro()

    # -- for compare
    def recorded_imus(self) -> list[lc.RecordedImu]:
        """IMUs in the telemetry: RAW_IMU (ArduPilot: mg, mrad/s), SCALED_IMU*, HIGHRES_IMU."""
        out = []
        lg = self.params.get("INS_GYRO_FILTER")
        la = self.params.get("INS_ACCEL_FILTER")
        for typ, k in (("RAW_IMU", 0), ("SCALED_IMU", 0), ("SCALED_IMU2", 1), ("SCALED_IMU3", 2),
                       ("HIGHRES_IMU", 0)):
            tab = self.tl.msgs.get(typ)
            if tab is None or len(tab["_t_us"]) < 2 or (typ == "RAW_IMU" and self.autopilot != 3):
                continue
            acc = np.column_stack([tab["xacc"], tab["yacc"], tab["zacc"]])
            gyr = np.column_stack([tab["xgyro"], tab["ygyro"], tab["zgyro"]])
            if typ != "HIGHRES_IMU":  # mg and mrad/s
                acc = acc * (GRAVITY_MSS / 1000.0)
                gyr = gyr / 1000.0
            sfx = str(k + 1)
            off = np.array([float(self.params.get(f"INS_POS{sfx}_{a}", 0.0) or 0.0) for a in "XYZ"])
            ap = self.autopilot == 3
            t = self._boot_to_t(typ)
            o = np.argsort(t, kind="stable")
            keep = np.r_[True, np.diff(t[o]) > 0]
            o = o[keep]
            t, gyr, acc = t[o], gyr[o], acc[o]
            out.append(lc.RecordedImu(typ, t, gyr, acc,
                                      float(lg) if ap and lg else None,
                                      float(la) if ap and la else None, off))
        return out

    def motor_signal(self) -> Any:
        """Motor outputs for the vibration model: the motor channels of ``SERVO_OUTPUT_RAW``
        (ArduPilot's SERVOn_FUNCTION, PWM normalised to 0..1), received times moved onto the boot clock; None
        without them."""
        tab = self.tl.msgs.get("SERVO_OUTPUT_RAW")
        if tab is None or len(tab["_t_us"]) < 2 or self.autopilot != 3:
            return None
        found = lc.ardupilot_motor_pwm(self.params, None)
        if found is None:
            return None
        chans, ranges = found
        t = self._rx_t("SERVO_OUTPUT_RAW")
        vals = np.column_stack([tab[f"servo{c}_raw"] for c in chans if c <= 16])
        if vals.shape[1] != len(chans):
            return None
        return lc.motor_signal_from(t, vals, ranges, "throttle", "SERVO_OUTPUT_RAW", [f"servo{c}" for c in chans])

    def parameters(self) -> dict[str, float]:
        return dict(self.params)
