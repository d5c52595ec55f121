"""PX4 SITL simulator MAVLink interface: ``sitl+px4://HOST:PORT`` (default 127.0.0.1:4560).

agisim-replay plays the simulator that PX4's ``simulator_mavlink`` module talks to
(``src/modules/simulation/simulator_mavlink``; the Gazebo Classic ``mavlink_interface`` is
the reference simulator side):

* the bridge listens on TCP HOST:PORT; PX4 connects to it (``simulator_mavlink start -c
  4560``, or ``-h $PX4_SIM_HOSTNAME 4560`` for a remote simulator) and sends HEARTBEAT and a
  COMMAND_LONG ``MAV_CMD_SET_MESSAGE_INTERVAL`` for HIL_STATE_QUATERNION (ground truth);
* MAVLink 2 (pymavlink ``common`` dialect), system id 1, component ``MAV_COMP_ID_IMU`` (200);
* HIL_SENSOR at the IMU rate, ``id`` = sensor id (0 = the IMU PX4's lockstep clock follows),
  ``fields_updated`` with PX4's ``SensorSource`` bits: accel 0b111 and gyro 0b111000 in every
  message, mag 0b111000000 at ``mag_rate_hz``, baro 0b1101000000000 (abs pressure, pressure
  altitude, temperature) at ``baro_rate_hz``, differential pressure 0b10000000000 with
  ``airspeed=1``; HIL_GPS at ``gps_rate_hz`` (default 10); HIL_STATE_QUATERNION at the
  interval PX4 asked for; HEARTBEAT at 1 Hz of simulation time;
* lockstep as the Gazebo simulator does it: until PX4's first HIL_ACTUATOR_CONTROLS the
  samples go out at the real-time rate (PX4 boots on that clock); from then on the next
  HIL_SENSOR is sent only after a HIL_ACTUATOR_CONTROLS arrived (``lockstep=0`` keeps the
  real-time rate throughout). PX4 sets its clock from ``time_usec``.

Values (IMU body frame b_I, FRD; NED): ``xacc..zacc`` specific force m/s², ``xgyro..zgyro``
rad/s (``signals=meas`` with IMU errors, or ``true``); ``time_usec`` µs since the start of the
first interval served (so PX4's clock starts near 0, like Gazebo's). Magnetic field in gauss,
resolved in b_I from the NED field of ``mag=wmm`` (World Magnetic Model via the pygeomag
package), ``dipole`` (IGRF-13 2020 tilted dipole, ~10° declination error), ``N,E,D`` gauss,
or ``off``. Barometer from the ISA standard atmosphere at the ellipsoidal height (no geoid
model: PX4 sees h as AMSL). Differential pressure ``0.5 rho u |u|`` with u the body-x air
velocity (no wind). HIL_GPS: ``lat``/``lon`` 1e7 deg, ``alt`` mm (ellipsoidal height),
``eph``/``epv`` cm, ``vel``/``vn``/``ve``/``vd`` cm/s, ``cog`` cdeg (65535 below 0.1 m/s);
with ``--gnss`` the run's virtual GNSS fixes are sent instead, one HIL_GPS per fix,
``fix_type`` 3, ``satellites_visible``; ``time_usec`` UTC µs when the stream has a real epoch.

Options (URL query or ``[sink_options.px4]``): ``timeout_s`` (10: longest lockstep wait),
``connect_timeout_s`` (60), ``signals``, ``gps_rate_hz``, ``mag``, ``mag_rate_hz`` (100),
``baro_rate_hz`` (50), ``airspeed``, ``lockstep``, ``sensor_id``, ``system_id``,
``component_id``, ``satellites`` (10), ``gps_eph_m`` (0.5), ``gps_epv_m`` (0.8), ``year``
(decimal year for the magnetic model; default from the stream's epoch, else 2025.5).
"""

from __future__ import annotations

import select
import socket
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from agisim_replay.core.rotation import dcm_to_quat
from agisim_replay.core.sensors import FieldModel, dynamic_pressure, forward_airspeed, isa, isa_altitude
from agisim_replay.errors import SinkError, UsageError
from agisim_replay.plugins import ImuSink
from agisim_replay.records import ImuChunk, RunInfo

from ._options import as_bool, as_choice, as_nonnegative_float, as_positive_float, collect_options
from .mavlink_out import gps_velocity_fields
from .sitl_ardupilot import check_finite, listen_socket, parse_endpoint

Array = np.ndarray

# PX4 SimulatorMavlink SensorSource bits
ACCEL = 0b111
GYRO = 0b111000
MAG = 0b111000000
BARO = 0b1101000000000
DIFF_PRESS = 0b10000000000

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MSG_ID_HIL_STATE_QUATERNION = 115

def _mavlink2() -> Any:
    from pymavlink.dialects.v20 import common

    return common


def as_int_range(lo: int, hi: int) -> Callable[[Any, str], int]:
    def conv(value: Any, name: str) -> int:
        try:
            out = int(str(value), 10) if not isinstance(value, int) else value
        except ValueError as err:
            raise UsageError(f"option {name} must be an integer, got {value!r}") from err
        if not lo <= out <= hi:
            raise UsageError(f"option {name} must be in {lo}..{hi}, got {value!r}")
        return out

    return conv


def as_mag(value: Any, name: str) -> Any:
    if isinstance(value, str) and value.strip().lower() in ("wmm", "dipole", "off"):
        return value.strip().lower()
    items = value.split(",") if isinstance(value, str) else value
    try:
        vec = np.array([float(v) for v in items])
    except (TypeError, ValueError) as err:
        raise UsageError(f"option {name} must be wmm, dipole, off or N,E,D gauss") from err
    if vec.shape != (3,) or not np.all(np.isfinite(vec)):
        raise UsageError(f"option {name} must be wmm, dipole, off or N,E,D gauss, got {value!r}")
    return vec


def as_year(value: Any, name: str) -> float:
    out = as_positive_float(value, name)
    if not 1900 <= out <= 2100:
        raise UsageError(f"option {name} must be a decimal year, got {value!r}")
    return out


class _Rate:
    """Sends at ``period_us`` of simulation time (first at the first opportunity)."""

    def __init__(self, period_us: float | None) -> None:
        self.period_us = period_us
        self.next_us: float | None = None

    def due(self, t_us: int) -> bool:
        if self.period_us is None:
            return False
        if self.next_us is None or t_us >= self.next_us:
            nxt = (self.next_us if self.next_us is not None else t_us) + self.period_us
            # fall back on the grid after a gap instead of bursting to catch up
            self.next_us = nxt if nxt > t_us else t_us + self.period_us
            return True
        return False



def _i32(x: Array) -> list[int]:
    return np.clip(np.round(x), -(2**31), 2**31 - 1).astype(np.int64).tolist()


def _i16(x: Array) -> list[int]:
    return np.clip(np.round(x), -32768, 32767).astype(np.int64).tolist()


def _hil_gps_fields(lat_rad: Array, lon_rad: Array, h_m: Array, v_n: Array, prefix: str = "") -> dict[str, list[Any]]:
    """HIL_GPS fields per row: lat/lon 1e-7 deg, alt mm, ground speed and NED velocity cm/s,
    course over ground cdeg (65535, unknown, below 0.1 m/s); keys ``prefix`` + name."""
    vel, cog = gps_velocity_fields(v_n)
    return {
        prefix + "lat_e7": _i32(np.degrees(lat_rad) * 1e7),
        prefix + "lon_e7": _i32(np.degrees(lon_rad) * 1e7),
        prefix + "alt_mm": _i32(h_m * 1e3),
        prefix + "vel_cms": vel.tolist(),
        prefix + "vned_cms": np.stack([_i16(v_n[:, i] * 100) for i in range(3)], 1).tolist(),
        prefix + "cog": cog.tolist(),
    }

class Px4SimulatorBridge(ImuSink):
    """PX4 simulator MAVLink interface over TCP: HIL_SENSOR/HIL_GPS, lockstep on actuators."""

    lockstep = True
    section = "px4"
    imu_mount = "body"  # an autopilot's own IMU is fixed to the airframe (the gimbal IMU is a payload's)
    paces_itself = True  # --realtime: waits for each sample's deadline before sending it
    lead_in_s = 30.0  # the estimator aligns and the sensors calibrate while the vehicle is still

    OPTIONS: dict[str, tuple[Callable[[Any, str], Any], Any]] = {
        "timeout_s": (as_positive_float, 10.0),
        "connect_timeout_s": (as_positive_float, 60.0),
        "signals": (as_choice(("meas", "true")), "meas"),
        "gps_rate_hz": (as_positive_float, 10.0),
        # what PX4's SITL start-up assumes: px4-rc.mavlinksim sets EKF2_GPS_DELAY 10 (ms)
        "gps_delay_s": (as_nonnegative_float, 0.010),
        "mag": (as_mag, "wmm"),
        "mag_rate_hz": (as_positive_float, 100.0),
        "baro_rate_hz": (as_positive_float, 50.0),
        "airspeed": (as_bool, False),
        "lockstep": (as_bool, True),
        "sensor_id": (as_int_range(0, 255), 0),
        "system_id": (as_int_range(1, 255), 1),
        "component_id": (as_int_range(0, 255), 200),
        "satellites": (as_int_range(0, 255), 10),
        "gps_eph_m": (as_positive_float, 0.5),
        "gps_epv_m": (as_positive_float, 0.8),
        "year": (as_year, None),
    }

    def __init__(self, target: str, options: dict[str, Any]) -> None:
        super().__init__(target, options)
        self.host, self.port, query = parse_endpoint(target, 4560)
        self.opts = collect_options(self.OPTIONS, query, options, "sitl+px4")
        self.quiet = bool(options.get("quiet", False))
        self._pacer: Any = None
        mag = self.opts["mag"]
        self._mag_on = not (isinstance(mag, str) and mag == "off")
        # the field model of the run's magnetometer (core.sensors): gauss here, tesla there
        self._field_spec: Any = (mag * 1e-4) if isinstance(mag, np.ndarray) else mag
        self._field = FieldModel(self._field_spec, self.opts["year"]) if self._mag_on else None
        self._mav = _mavlink2().MAVLink(
            None, srcSystem=self.opts["system_id"], srcComponent=self.opts["component_id"]
        )
        self._mav.robust_parsing = True
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._base_ns: int | None = None
        self._epoch_ns = 0
        self._wall0: float | None = None
        self._t0_us = 0
        self.lockstep_active = False
        self.lockstep_from: int | None = None
        self._actuators_pending = 0
        self.actuators = 0
        self.sent = 0
        self.gps_sent = 0
        self.state_sent = 0
        self.px4_heartbeat = False
        self._gps = _Rate(1e6 / self.opts["gps_rate_hz"])
        self._gps_delay_us = int(round(self.opts["gps_delay_s"] * 1e6))
        self._hist: tuple[Array, ...] | None = None  # truth of the last samples: (t_s, lat, lon, h, v_n)
        self._magrate = _Rate(1e6 / self.opts["mag_rate_hz"])
        self._baro = _Rate(1e6 / self.opts["baro_rate_hz"])
        self._hb = _Rate(1e6)
        self._state = _Rate(None)

    # ------------------------------------------------------------- ImuSink
    def set_pacer(self, pacer: Any) -> None:
        self._pacer = pacer

    def sensor_needs(self) -> dict[str, dict[str, Any]]:
        """PX4 fails a magnetometer or barometer whose values repeat (sensors' DataValidator:
        STALE): HIL_SENSOR carries the run's sensor models, with their noise."""
        needs: dict[str, dict[str, Any]] = {"baro": {}}
        if self._mag_on:
            needs["mag"] = {"field": self._field_spec} | ({"year": self.opts["year"]} if self.opts["year"] else {})
        if self.opts["airspeed"]:
            needs["airspeed"] = {}
        return needs

    def samples_sent(self) -> int:
        return self.sent

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); useful with port 0."""
        if self._listener is None:
            return (self.host, self.port)
        host, port = self._listener.getsockname()[:2]
        return (host, port)

    def open(self, info: RunInfo) -> None:
        self._epoch_ns = int(info.t0_ns)
        self._listener = listen_socket("tcp", self.host, self.port, "PX4 SITL")

    def write(self, chunk: ImuChunk) -> None:
        n = len(chunk)
        if n == 0:
            return
        if self._listener is None:
            raise SinkError("sitl+px4: write() before open()")
        if self._conn is None:
            self._accept()
        time_ns = chunk.time_ns()
        if self._base_ns is None:
            self._base_ns = int(time_ns[0]) - int(round(float(chunk.dt_s[0]) * 1e9))
        rows = self._rows(chunk)
        for k in range(n):
            t_us = int((int(time_ns[k]) - self._base_ns) // 1000)
            if self.sent == 0:
                self._t0_us, self._wall0 = t_us, time.monotonic()
            else:
                self._wait_turn(t_us)
            if self._pacer is not None:
                self._pacer(float(chunk.t_s[k]))  # --realtime/--speed: the sample's deadline
            self._send(self._pack(rows, k, t_us, int(time_ns[k])))
            self.sent += 1

    def close(self, status: str) -> str | None:
        for s in (self._conn, self._listener):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self._conn = self._listener = None
        if self._peer is None:
            return None
        lock = (f"lockstep from sample {self.lockstep_from}" if self.lockstep_from is not None
                else "no lockstep")
        return (
            f"PX4 SITL {self._peer[0]}:{self._peer[1]}: sent {self.sent} HIL_SENSOR, "
            f"{self.gps_sent} HIL_GPS, {self.state_sent} HIL_STATE_QUATERNION; "
            f"{self.actuators} HIL_ACTUATOR_CONTROLS, {lock}"
        )

    # ------------------------------------------------------------- connection
    def _accept(self) -> None:
        assert self._listener is not None
        host, port = self.address
        if not self.quiet:
            print(
                f"agisim-replay: PX4 simulator interface listening on tcp {host}:{port}; start "
                f"PX4 SITL without a simulator (make px4_sitl none_iris, PX4_SIM_HOSTNAME for a "
                f"remote host)",
                file=sys.stderr,
            )
        wait = self.opts["connect_timeout_s"]
        self._listener.settimeout(wait)
        try:
            conn, addr = self._listener.accept()
        except TimeoutError:
            raise SinkError(
                f"no PX4 SITL connected to tcp {host}:{port} within {wait:g} s "
                f"(start it with: make px4_sitl none_iris; PX4 connects to its simulator only when it "
                f"starts, so a new bridge needs a new PX4)"
            ) from None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(True)
        self._conn = conn
        self._peer = (addr[0], addr[1])

    def _closed(self, why: str = "") -> SinkError:
        peer = f"{self._peer[0]}:{self._peer[1]}" if self._peer else "PX4"
        return SinkError(f"PX4 SITL at {peer} closed the connection after {self.sent} samples{why}")

    def _send(self, data: bytes) -> None:
        assert self._conn is not None
        try:
            self._conn.sendall(data)
        except (BrokenPipeError, ConnectionResetError, ConnectionAbortedError) as err:
            raise self._closed() from err
        except OSError as err:
            raise SinkError(f"cannot send to PX4 SITL: {err.strerror or err}") from err

    def _receive(self, timeout: float) -> bool:
        """Read what PX4 sent within ``timeout`` s; True if anything arrived."""
        conn = self._conn
        assert conn is not None
        ready, _, _ = select.select([conn], [], [], max(timeout, 0.0))
        if not ready:
            return False
        try:
            data = conn.recv(65536)
        except (ConnectionResetError, ConnectionAbortedError) as err:
            raise self._closed() from err
        if not data:
            raise self._closed()
        for msg in self._mav.parse_buffer(data) or []:
            self._handle(msg)
        return True

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "HIL_ACTUATOR_CONTROLS":
            self.actuators += 1
            self._actuators_pending += 1
        elif kind == "COMMAND_LONG":
            if int(msg.command) == MAV_CMD_SET_MESSAGE_INTERVAL and int(
                round(msg.param1)
            ) == MSG_ID_HIL_STATE_QUATERNION:
                interval = float(msg.param2)
                self._state = _Rate(interval if interval > 0 else None)
        elif kind == "HEARTBEAT":
            self.px4_heartbeat = True

    def _wait_turn(self, t_us: int) -> None:
        """Before the next sample: wait for PX4's actuator reply (lockstep) or the wall clock."""
        if self.lockstep_active:
            deadline = time.monotonic() + self.opts["timeout_s"]
            while self._actuators_pending == 0:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise SinkError(
                        f"PX4 SITL sent no HIL_ACTUATOR_CONTROLS for {self.opts['timeout_s']:g} s "
                        f"after {self.sent} samples (lockstep stalled)"
                    )
                self._receive(remaining)
            self._actuators_pending = 0
            return
        # free-running at the real-time rate until the first actuator message (a paced run's
        # pacer sets the rate itself: at its speed)
        assert self._wall0 is not None
        target = self._wall0 + (t_us - self._t0_us) * 1e-6 if self._pacer is None else 0.0
        while True:
            if self._actuators_pending and self.opts["lockstep"]:
                self.lockstep_active = True
                self.lockstep_from = self.sent
                self._actuators_pending = 0
                return
            remaining = target - time.monotonic()
            if remaining <= 0:
                # drain what is waiting without blocking, then go on
                while self._receive(0.0):
                    pass
                if self._actuators_pending and self.opts["lockstep"]:
                    continue
                self._actuators_pending = 0
                return
            self._receive(remaining)

    # ------------------------------------------------------------- messages
    def _rows(self, chunk: ImuChunk) -> dict[str, list[Any]]:
        """Everything per sample, vectorised, as Python lists for the per-message loop."""
        sig = chunk.meas if self.opts["signals"] == "meas" else chunk.true
        imu = chunk.imu
        ex = chunk.extra
        C = np.asarray(imu.C_b_n, dtype=float)
        v_n = np.asarray(imu.v_n, dtype=float)
        n = len(chunk)
        # sensors: the run's models (core.sensors, with their errors) from the chunk; a chunk made
        # without them (not by the pipeline) gets the error-free models
        if "baro_pressure_pa" in ex:
            p, T = np.asarray(ex["baro_pressure_pa"], dtype=float), np.asarray(ex["baro_temperature_k"], dtype=float)
        else:
            p, T, _ = isa(imu.h_m)
        plat = chunk.platform
        u = np.asarray(ex["airspeed_mps"], dtype=float) if "airspeed_mps" in ex else \
            forward_airspeed(plat.C_b_n, plat.v_n, np.zeros(3))
        if "diff_pressure_pa" in ex:
            diff_pa = np.asarray(ex["diff_pressure_pa"], dtype=float)
        else:
            diff_pa = dynamic_pressure(u, isa(imu.h_m)[2])
        if not self._mag_on:
            B_b = np.zeros((n, 3))
        elif "mag_bI_T" in ex:
            B_b = np.asarray(ex["mag_bI_T"], dtype=float) * 1e4  # T -> gauss
        else:
            assert self._field is not None
            B_n = self._field.field_n(imu.lat_rad, imu.lon_rad, imu.h_m, chunk.t_s, chunk.t0_ns)
            B_b = np.einsum("nji,nj->ni", C, B_n) * 1e4
        quat = dcm_to_quat(C)
        check_finite(chunk, {"accel": sig.f_ibI_bI, "gyro": sig.omega_ibI_bI, "velocity": v_n,
                             "attitude": quat, "height": imu.h_m}, "sitl+px4")
        true = chunk.true
        gps = _hil_gps_fields(imu.lat_rad, imu.lon_rad, np.asarray(imu.h_m), v_n)
        gps |= _hil_gps_fields(*self._delayed_truth(chunk), prefix="d_")
        if "gnss_valid" in chunk.extra:  # the run's virtual GNSS (--gnss) replaces the truth fixes
            ex = chunk.extra
            valid = np.asarray(ex["gnss_valid"], dtype=bool)
            g_v = np.where(valid[:, None], np.nan_to_num(np.asarray(ex["gnss_v_n"], dtype=float)), 0.0)
            gps |= {"gnss_valid": valid.tolist()} | _hil_gps_fields(
                np.nan_to_num(ex["gnss_lat_rad"]), np.nan_to_num(ex["gnss_lon_rad"]),
                np.nan_to_num(np.asarray(ex["gnss_h_m"], dtype=float)), g_v, prefix="g_")
        return gps | {
            "acc": np.asarray(sig.f_ibI_bI, dtype=float).tolist(),
            "gyro": np.asarray(sig.omega_ibI_bI, dtype=float).tolist(),
            "mag": B_b.tolist(),
            "press_hpa": (p * 1e-2).tolist(),
            "temp_c": (T - 273.15).tolist(),
            "alt_m": isa_altitude(p).tolist(),  # the pressure altitude of the pressure sent
            "diff_hpa": (diff_pa * 1e-2).tolist(),
            "quat": quat.tolist(),
            "rates": np.asarray(true.omega_ibI_bI, dtype=float).tolist(),
            "acc_mg": np.stack(
                [_i16(true.f_ibI_bI[:, i] / 9.80665 * 1e3) for i in range(3)], 1
            ).tolist(),
            "tas_cms": np.clip(np.round(u * 100), 0, 65535).astype(np.int64).tolist(),
        }

    def _delayed_truth(self, chunk: ImuChunk) -> tuple[Array, Array, Array, Array]:
        """(lat, lon, h, v_n) of b_I ``gps_delay_s`` before each sample: a fix sent with a
        HIL_SENSOR describes the vehicle that long ago, the delay PX4 compensates by
        EKF2_GPS_DELAY (linear between the samples; the first samples of a stream hold its
        first state). The last samples are carried to the next chunk."""
        imu = chunk.imu
        cols = (np.asarray(chunk.t_s, dtype=float), np.asarray(imu.lat_rad, dtype=float),
                np.asarray(imu.lon_rad, dtype=float), np.asarray(imu.h_m, dtype=float), np.asarray(imu.v_n, dtype=float))
        if self._hist is not None and self._hist[0][-1] < cols[0][0]:
            cols = tuple(np.concatenate([h, c]) for h, c in zip(self._hist, cols, strict=True))
        t = cols[0]
        delay = self.opts["gps_delay_s"]
        want = np.asarray(chunk.t_s, dtype=float) - delay
        out = [np.interp(want, t, c) for c in cols[1:4]]
        out.append(np.stack([np.interp(want, t, cols[4][:, i]) for i in range(3)], axis=1))
        keep = t >= t[-1] - delay - 2.0 * float(chunk.dt_s[-1])
        self._hist = tuple(c[keep] for c in cols)
        return out[0], out[1], out[2], out[3]

    def _pack(self, r: dict[str, list[Any]], k: int, t_us: int, t_abs_ns: int) -> bytes:
        m = _mavlink2()
        mav = self._mav
        o = self.opts
        out = []
        if self._hb.due(t_us):
            out.append(m.MAVLink_heartbeat_message(
                m.MAV_TYPE_GENERIC, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(mav))
        fields = ACCEL | GYRO
        if self._mag_on and self._magrate.due(t_us):
            fields |= MAG
        if self._baro.due(t_us):
            fields |= BARO
        if o["airspeed"]:
            fields |= DIFF_PRESS
        a, g, b = r["acc"][k], r["gyro"][k], r["mag"][k]
        out.append(m.MAVLink_hil_sensor_message(
            t_us, a[0], a[1], a[2], g[0], g[1], g[2], b[0], b[1], b[2],
            r["press_hpa"][k], r["diff_hpa"][k], r["alt_m"][k], r["temp_c"][k], fields,
            o["sensor_id"]).pack(mav))
        virtual = "gnss_valid" in r
        if r["gnss_valid"][k] if virtual else self._gps.due(t_us):
            g = "g_" if virtual else "d_"
            vn = r[g + "vned_cms"][k]
            # time_usec: the fix's time of validity (UTC when the stream has a real epoch)
            lag = 0 if virtual else self._gps_delay_us
            t_gps = max(0, t_abs_ns // 1000 - lag if self._epoch_ns > 0 else t_us - lag)
            out.append(m.MAVLink_hil_gps_message(
                t_gps, 3, r[g + "lat_e7"][k], r[g + "lon_e7"][k], r[g + "alt_mm"][k],
                int(round(o["gps_eph_m"] * 100)), int(round(o["gps_epv_m"] * 100)),
                r[g + "vel_cms"][k], vn[0], vn[1], vn[2], r[g + "cog"][k], o["satellites"], 0, 0,
            ).pack(mav))
            self.gps_sent += 1
        if self._state.due(t_us):
            vn, acc = r["vned_cms"][k], r["acc_mg"][k]
            w = r["rates"][k]
            out.append(m.MAVLink_hil_state_quaternion_message(
                t_us, r["quat"][k], w[0], w[1], w[2], r["lat_e7"][k], r["lon_e7"][k],
                r["alt_mm"][k], vn[0], vn[1], vn[2], r["tas_cms"][k], r["tas_cms"][k],
                acc[0], acc[1], acc[2]).pack(mav))
            self.state_sent += 1
        return b"".join(out)
