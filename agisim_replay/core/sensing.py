"""What one IMU senses before its error model: the motion's truth plus the airframe's vibration,
through the chip's front end (DESIGN §1: a core stage after kinematics, before the error model).

``SensingStage.apply`` takes the error-free interval averages of one chunk and, in exact mode,
the truth at the four Lobatto nodes of every interval, and returns the signals the chip hands to
the host (:mod:`.frontend` for the chain, :mod:`.vibration` for the vibration). Without a front
end the vibration is averaged over each output interval like the truth (the ideal integrating
sensor). Without vibration and front end the stage is not built at all: the pipeline's output is
today's, bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import UsageError
from ..records import ImuSignals, PoseTruth
from .frontend import ChipChannel, FrontEnd, FrontEndChannel, chain_response
from .vibration import SENSORS, MotorSignal, SensorVibrationStream, VibrationModel, flight_phase, platform_rate_rps

Array = np.ndarray
#: the truth at the Lobatto nodes of each interval, for f and omega: (start, interior, end) each
Nodes = tuple[tuple[Array, Array, Array], tuple[Array, Array, Array]]


class SensingStage:
    """Vibration and front end of one IMU at ``out_rate_hz`` (seed stream ``stream`` of ``seed``;
    ``motor``: the log's motor signal for lines and envelope, or None)."""

    def __init__(self, vibration: VibrationModel | None, front: FrontEnd | None, out_rate_hz: float,
                 seed: int = 0, stream: int = 0, motor: MotorSignal | None = None) -> None:
        self.vibration, self.front = vibration, front
        self.dt_s = 1.0 / float(out_rate_hz)
        self.channels: dict[str, FrontEndChannel] = {}
        self.carries: dict[str, Any] = {}
        self.streams: dict[str, SensorVibrationStream] = {}
        self.ratio: dict[str, int] = {}
        for name in SENSORS:
            ch: ChipChannel | None = getattr(front, name) if front is not None else None
            R = 1
            if front is not None and ch is not None:
                R = front.ratio(ch, out_rate_hz)
                self.channels[name] = FrontEndChannel(ch, out_rate_hz, front.mode, R)
                self.carries[name] = self.channels[name].initial_carry()
            self.ratio[name] = R
            sv = vibration.sensor(name) if vibration is not None else None
            if sv is not None:
                mode = front.mode if front is not None else "integrate"

                def response(f: Array, ch: Any = ch, mode: str = mode) -> Array:
                    return chain_response(f, ch, out_rate_hz, mode)

                self.streams[name] = SensorVibrationStream(name, sv, out_rate_hz, response, R, seed, stream, motor)
        #: the flight phase's carries (platform attitude, rate RMS and phase), when an envelope follows it
        self.by_phase = any(vs.env.by_phase for vs in self.streams.values())
        self._C_last: Array | None = None
        self._phase_carry: Array | None = None

    @property
    def needs_nodes(self) -> bool:
        """True when the stage needs the truth inside each interval (a front end)."""
        return self.front is not None

    def restart(self) -> None:
        """A new clean segment: the chip's filters start again (the vibration runs on)."""
        for name, ch in self.channels.items():
            self.carries[name] = ch.initial_carry()
        self._C_last, self._phase_carry = None, None  # the platform's motion restarts after a gap

    def phase(self, platform: PoseTruth, dt_s: float) -> Array:
        """The flight phase (n,) at the chunk's instants from the platform's truth (carried)."""
        rate, self._C_last = platform_rate_rps(platform.C_b_n, dt_s, self._C_last)
        v = platform.v_n
        m, self._phase_carry = flight_phase(dt_s, np.hypot(v[:, 0], v[:, 1]), -v[:, 2], rate, self._phase_carry)
        return m

    def apply(self, t_end: Array, true: ImuSignals, nodes: Nodes | None = None,
              platform: PoseTruth | None = None) -> ImuSignals:
        """Sensed (f, omega) of one chunk: ``t_end`` (n,) s interval ends, ``true`` the error-free
        interval averages, ``nodes`` the truth at each interval's Lobatto nodes for f and omega,
        each (start (n, 3), interior (2n, 3), end (n, 3)) (needed with a front end), ``platform``
        the platform's truth at ``t_end`` (the flight phase of an envelope that follows it)."""
        dt = self.dt_s
        phase = self.phase(platform, dt) if self.by_phase and platform is not None and len(t_end) else None
        out: dict[str, Array] = {}
        subs: dict[int, Array] = {}
        for k, name in enumerate(SENSORS):
            vs = self.streams.get(name)
            if name in self.channels:
                if nodes is None:
                    raise UsageError("the sensor front end needs kinematics 'exact' (the truth inside each interval)")
                R = self.ratio[name]
                lines = None
                if vs is not None and vs.sv.lines:
                    if R not in subs:  # the ODR sub-interval ends
                        subs[R] = (t_end[:, None] - dt + (np.arange(R) + 1.0)[None, :] * (dt / R)).ravel()
                    lines = vs.lines(subs[R], dt / R)
                x, self.carries[name] = self.channels[name].apply(nodes[k], lines, self.carries[name])
            else:
                x = (true.f_ibI_bI if name == "accel" else true.omega_ibI_bI).copy()
                if vs is not None:
                    lines = vs.lines(t_end, dt)
                    if lines is not None:
                        x += lines
            if vs is not None:
                x += vs.broadband(t_end, phase)
            out[name] = x
        f, w = out["accel"], out["gyro"]
        return ImuSignals(f, w, f * dt, w * dt)

    def describe(self) -> dict[str, Any]:
        return {"front_end": self.front.describe() if self.front is not None else None,
                "vibration": self.vibration.source if self.vibration is not None else None}


__all__ = ["SensingStage", "Nodes"]
