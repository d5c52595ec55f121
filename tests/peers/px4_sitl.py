"""PX4's side of the simulator MAVLink interface, as its ``simulator_mavlink`` module plays it:

* TCP client: connects to the simulator's port (retrying until the simulator accepts), then
  sends HEARTBEAT (autopilot MAV_AUTOPILOT_PX4) and COMMAND_LONG
  MAV_CMD_SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION, 5000 µs) for ground truth;
* parses MAVLink 2: HIL_SENSOR (the clock follows ``time_usec`` of sensor id 0), HIL_GPS,
  HIL_STATE_QUATERNION, HEARTBEAT;
* lockstep: after booting (the first ``boot_sensors`` HIL_SENSOR go unanswered, as while PX4's
  actuator outputs are not yet published) it answers every HIL_SENSOR with one
  HIL_ACTUATOR_CONTROLS (``time_usec`` = its clock, ``flags`` bit 0 = lockstep).

It connects once, as ``SimulatorMavlink::run`` does (a ``connect()`` loop until the simulator
accepts, then only reads; no reconnect), and reads what ``SimulatorMavlink::handle_message``
reads: HIL_SENSOR (``handle_message_hil_sensor``), HIL_GPS (``handle_message_hil_gps``: lat/lon
1e7 deg, alt mm, eph/epv cm, vel/vn/ve/vd cm/s, cog cdeg, fix_type, satellites_visible, stamped
when it arrives) and HIL_STATE_QUATERNION (``handle_message_hil_state_quaternion``).

What PX4 makes of HIL_SENSOR follows ``SimulatorMavlink::update_sensors`` (PX4-Autopilot
``src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp``): a sensor is updated only when
its ``fields_updated`` bits are all set; baro ``pressure`` Pa = ``abs_pressure`` hPa × 100 and
``temperature`` °C, differential pressure Pa = ``diff_pressure`` hPa × 100, the magnetometer in
gauss as sent. The sensors module votes each of them through ``DataValidator``
(``src/modules/sensors/data_validator/DataValidator.cpp``, :class:`DataValidator` below), which
fails a sensor as STALE when its value repeats.

Everything bounded: 127.0.0.1, finite counts, timeouts.
"""

from __future__ import annotations

import select
import socket
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2


class DataValidator:
    """PX4's stale-data check, as ``DataValidator::put`` and ``DataValidator::confidence`` do it
    (DataValidator.cpp/.hpp): for each of the 3 dimensions (a scalar sensor puts its value and
    two zeros), ``fabsf(_value[i] - val[i]) < 0.000001f`` counts one more equal value, anything
    else resets the count to 0 ("accumulated also between axes"); more than
    ``VALUE_EQUAL_COUNT_DEFAULT`` (100) equal values in a row is ``ERROR_FLAG_STALE_DATA``."""

    VALUE_EQUAL_COUNT_DEFAULT = 100

    def __init__(self) -> None:
        self.value = np.zeros(3, dtype=np.float32)
        self.time_last = 0
        self.equal_count = 0
        self.max_equal_count = 0
        self.puts = 0

    def put(self, timestamp: int, val: Any) -> None:
        v = np.zeros(3, dtype=np.float32)
        vals = np.atleast_1d(np.asarray(val, dtype=np.float32))
        v[: len(vals)] = vals
        for i in range(3):
            if np.isfinite(v[i]):
                if self.time_last != 0:
                    if abs(np.float32(self.value[i] - v[i])) < np.float32(0.000001):
                        self.equal_count += 1
                    else:
                        self.equal_count = 0
                self.value[i] = v[i]
        self.max_equal_count = max(self.max_equal_count, self.equal_count)
        self.time_last = timestamp
        self.puts += 1

    @property
    def stale(self) -> bool:
        return self.equal_count > self.VALUE_EQUAL_COUNT_DEFAULT


# SensorSource bits of SimulatorMavlink.hpp
MAG_BITS, BARO_BITS, DIFF_PRESS_BITS = 0b111000000, 0b1101000000000, 0b10000000000


def px4_sensor_view(sensors: list[Any]) -> dict[str, Any]:
    """What ``SimulatorMavlink::update_sensors`` publishes from the HIL_SENSOR messages: the
    samples where each sensor was updated (its bits all set), in PX4's units (Pa, °C, gauss), and
    one :class:`DataValidator` per sensor fed as the voters are."""
    out: dict[str, Any] = {}
    for name, bits, get in (
        ("mag", MAG_BITS, lambda m: [m.xmag, m.ymag, m.zmag]),
        ("baro_pa", BARO_BITS, lambda m: m.abs_pressure * 100.0),
        ("temperature_c", BARO_BITS, lambda m: m.temperature),
        ("diff_pressure_pa", DIFF_PRESS_BITS, lambda m: m.diff_pressure * 100.0),
    ):
        rows = [m for m in sensors if m.fields_updated & bits == bits]
        vals = np.array([get(m) for m in rows], dtype=float)
        validator = DataValidator()
        for m, v in zip(rows, vals, strict=True):
            validator.put(m.time_usec, np.float32(v) if np.ndim(v) == 0 else np.asarray(v, dtype=np.float32))
        out[name] = vals
        out[name + "_t_us"] = np.array([m.time_usec for m in rows], dtype=np.int64)
        out[name + "_validator"] = validator
    return out


@dataclass
class Received:
    sensors: list[Any] = field(default_factory=list)
    gps: list[Any] = field(default_factory=list)
    states: list[Any] = field(default_factory=list)
    heartbeats: list[Any] = field(default_factory=list)
    arrival_s: list[float] = field(default_factory=list)  # wall time of each HIL_SENSOR
    order: list[str] = field(default_factory=list)
    other: list[str] = field(default_factory=list)


class Px4SitlPeer:
    """Plays PX4 SITL's simulator_mavlink against a simulator listening on ``addr``."""

    def __init__(
        self,
        addr: tuple[str, int],
        boot_sensors: int = 5,
        reply: bool = True,
        stop_replying_after: int | None = None,
        request_state_us: float = 5000.0,
    ) -> None:
        self.addr = addr
        self.boot_sensors = boot_sensors
        self.reply = reply
        self.stop_replying_after = stop_replying_after
        self.request_state_us = request_state_us
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.sock: socket.socket | None = None
        self.rx = Received()
        self.replies = 0
        self.clock_us = 0
        self.clock_errors = 0
        self.closed_by_simulator = False
        self.crc_errors = 0

    def connect(self, timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                s.connect(self.addr)
                break
            except OSError:
                s.close()
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.01)
        self.sock = s
        hb = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
        cmd = mavlink2.MAVLink_command_long_message(
            0, 0, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, self.request_state_us, 0, 0, 0, 0, 0)
        s.sendall(hb.pack(self.mav) + cmd.pack(self.mav))

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def _answer(self, sensor: Any) -> None:
        assert self.sock is not None
        msg = mavlink2.MAVLink_hil_actuator_controls_message(
            self.clock_us, [0.0] * 16, 1 | 128, 1)
        self.sock.sendall(msg.pack(self.mav))
        self.replies += 1

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        self.rx.order.append(kind)
        if kind == "HIL_SENSOR":
            self.rx.sensors.append(msg)
            self.rx.arrival_s.append(time.monotonic())
            if msg.id == 0:
                if msg.time_usec <= self.clock_us:
                    self.clock_errors += 1
                self.clock_us = msg.time_usec
            n = len(self.rx.sensors)
            answering = self.reply and n > self.boot_sensors and (
                self.stop_replying_after is None or n <= self.stop_replying_after)
            if answering:
                self._answer(msg)
        elif kind == "HIL_GPS":
            self.rx.gps.append(msg)
        elif kind == "HIL_STATE_QUATERNION":
            self.rx.states.append(msg)
        elif kind == "HEARTBEAT":
            self.rx.heartbeats.append(msg)
        elif kind == "BAD_DATA":
            self.crc_errors += 1
        else:
            self.rx.other.append(kind)

    def run(self, max_sensors: int, timeout: float = 5.0, idle_s: float = 2.0) -> None:
        """Exchange until ``max_sensors`` HIL_SENSOR, the simulator closes, or it is idle."""
        assert self.sock is not None
        deadline = time.monotonic() + timeout
        while len(self.rx.sensors) < max_sensors and time.monotonic() < deadline:
            ready, _, _ = select.select([self.sock], [], [], idle_s)
            if not ready:
                return
            data = self.sock.recv(65536)
            if not data:
                self.closed_by_simulator = True
                return
            for msg in self.mav.parse_buffer(data) or []:
                self._handle(msg)
