"""The sensor's front end: an internal output data rate with the chip's digital low-pass, then
``sample`` or ``integrate`` to the output rate (pure, chunked, carried).

A MEMS IMU does not hand over interval averages at the host's rate. Its ADC runs fast, the chip
decimates to its output data rate (ODR) and low-passes there (ICM-42688-P: the "UI filter";
BMI088: the bandwidth setting of its ODR), and the host either reads the newest ODR sample at its
own rate (``sample``) or integrates every ODR sample over its own interval (``integrate``, as PX4's
``sensor_combined`` does: ``Integrator::put`` adds ``(val + last_val) * dt / 2`` per sample, a
trapezoid, and resets at the output rate). Vibration above the output's Nyquist frequency
therefore aliases the way the chip and the host's choice make it.

Model, per sensor (accelerometer, gyro) and axis, with ``R = ODR / output rate`` (an integer):

1. ODR samples are the averages of the continuous signal over each ODR period (the chip's
   decimation from its ADC rate, taken as one box-car per ODR period),
2. the chip's low-pass: a digital Butterworth of the datasheet's order at its -3 dB bandwidth
   (``scipy.signal.butter(order, bw, fs=odr)``; the datasheets give order and bandwidth, the
   Butterworth shape is our assumption), started settled at the first value,
3. ``sample``: output k is the ODR sample at the output instant; ``integrate``: output k is the
   trapezoid of the R ODR samples of its interval with the last one of the previous interval,
   divided by the output period (the first interval of a segment starts from the first value).

Its closed-form response to a tone of frequency f (Hz) is :func:`chain_response`; an output
sequence at rate fs sees the tone at the alias ``|f - round(f / fs) fs|`` with that gain.

The truth needs the signal inside each output interval: exact mode evaluates f and omega at the
four Gauss–Lobatto nodes of every interval; the cubic through them (the polynomial whose Lobatto
integral is the emitted increment) gives each ODR sub-interval's average, :func:`subinterval_matrix`.
Its error is that of cubic interpolation, ~(2π f_m dt)^4/1000 relative for motion at f_m (1e-7 at
10 Hz, 200 Hz output): the truth's own dynamics are slow; what the front end shapes is vibration.

The error model (biases, noise, quantisation) stays after the front end and output-referred: its
densities are what the output's Allan deviation shows, so the front end filters the motion and the
vibration, not the sensor noise.

Presets carry their datasheet figures (:data:`FRONT_ENDS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..errors import UsageError
from .jit import kernel
from .kinematics import LOB_X

Array = np.ndarray
MODES = ("integrate", "sample")


@dataclass(frozen=True)
class ChipChannel:
    """One sensor's digital chain: ODR (Hz), low-pass order (0 = none) and -3 dB bandwidth (Hz)."""

    odr_hz: float
    order: int = 0
    bw_hz: float = math.inf

    def __post_init__(self) -> None:
        if not (math.isfinite(self.odr_hz) and self.odr_hz > 0):
            raise UsageError(f"front end ODR must be a positive number of Hz, got {self.odr_hz!r}")
        if self.order not in (0, 1, 2, 3, 4):
            raise UsageError(f"front end filter order must be 0..4, got {self.order!r}")
        if self.order and not (0 < self.bw_hz < 0.5 * self.odr_hz):
            raise UsageError(f"front end bandwidth must be in (0, ODR/2) = (0, {0.5 * self.odr_hz:g}) Hz, "
                             f"got {self.bw_hz!r}")

    def sos(self) -> Array:
        """Second-order sections (S, 6) of the chip's low-pass (an all-pass (1, 6) without one)."""
        if not self.order:
            return np.array([[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]])
        from scipy.signal import butter

        return np.ascontiguousarray(butter(self.order, self.bw_hz, fs=self.odr_hz, output="sos"))


@dataclass(frozen=True)
class FrontEnd:
    """A chip's front end for both sensors, how the host reads it, and where the numbers come from."""

    name: str
    accel: ChipChannel
    gyro: ChipChannel
    mode: str = "integrate"
    source: str = ""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise UsageError(f"front end mode must be 'integrate' or 'sample', got {self.mode!r}")

    def ratio(self, channel: ChipChannel, out_rate_hz: float) -> int:
        """ODR / output rate, which must be a whole number."""
        r = channel.odr_hz / out_rate_hz
        if r < 1.0 - 1e-9 or abs(r - round(r)) > 1e-9 * r:
            raise UsageError(f"front end {self.name}: ODR {channel.odr_hz:g} Hz must be a whole multiple of "
                             f"the IMU rate {out_rate_hz:g} Hz")
        return int(round(r))

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "mode": self.mode, "source": self.source,
                "accel": {"odr_hz": self.accel.odr_hz, "order": self.accel.order, "bw_hz": self.accel.bw_hz},
                "gyro": {"odr_hz": self.gyro.odr_hz, "order": self.gyro.order, "bw_hz": self.gyro.bw_hz}}


# ----------------------------------------------------------------------------- presets
#: ICM-42688-P ODRs (GYRO_CONFIG0 / ACCEL_CONFIG0, LN mode) and UI-filter bandwidth divisors
#: (GYRO_ACCEL_CONFIG0: index 0 = ODR/2, 1..7 = max(400 Hz, ODR)/4, /5, /8, /10, /16, /20, /40)
ICM42688_ODRS = (32000.0, 16000.0, 8000.0, 4000.0, 2000.0, 1000.0, 500.0, 200.0, 100.0, 50.0, 25.0, 12.5)
ICM42688_DIVS = (2, 4, 5, 8, 10, 16, 20, 40)
#: BMI088 gyro GYRO_BANDWIDTH settings: register value -> (ODR Hz, filter bandwidth Hz)
BMI088_GYRO = {0: (2000.0, 532.0), 1: (2000.0, 230.0), 2: (1000.0, 116.0), 3: (400.0, 47.0),
               4: (200.0, 23.0), 5: (100.0, 12.0), 6: (200.0, 64.0), 7: (100.0, 32.0)}
#: BMI088 accelerometer at ODR 1600 Hz: acc_bwp -> -3 dB bandwidth (Hz)
BMI088_ACCEL_1600 = {"normal": 280.0, "osr4": 145.0}


def _icm42688(opts: dict[str, Any]) -> FrontEnd:
    odr = float(opts.pop("odr_hz", 1000.0))
    div = int(opts.pop("ui_bw_div", 4))
    order = int(opts.pop("ui_order", 2))
    if odr not in ICM42688_ODRS:
        raise UsageError(f"ICM-42688-P odr_hz must be one of {', '.join(f'{x:g}' for x in ICM42688_ODRS)}, got {odr:g}")
    if div not in ICM42688_DIVS:
        raise UsageError(f"ICM-42688-P ui_bw_div must be one of {', '.join(map(str, ICM42688_DIVS))}, got {div}")
    if order not in (1, 2, 3):
        raise UsageError(f"ICM-42688-P ui_order must be 1, 2 or 3, got {order}")
    bw = odr / 2.0 if div == 2 else max(400.0, odr) / div
    if bw >= 0.5 * odr:  # ODR/2 (and max(400, ODR)/4 below 800 Hz) is the Nyquist edge: keep it just inside
        bw = 0.45 * odr
    ch = ChipChannel(odr, order, bw)
    return FrontEnd("icm-42688-p", ch, ch, source=(
        "TDK InvenSense ICM-42688-P datasheet DS-000347: ODR 1 kHz default (GYRO_CONFIG0/ACCEL_CONFIG0), "
        "UI filter bandwidth max(400 Hz, ODR)/4 by default (GYRO_ACCEL_CONFIG0), UI filter order 2nd by "
        f"default (GYRO_CONFIG1/ACCEL_CONFIG1); here ODR {odr:g} Hz, BW {bw:g} Hz, order {order} "
        "(Butterworth shape assumed; the anti-alias and notch filters are not modelled)"))


def _bmi088(opts: dict[str, Any]) -> FrontEnd:
    reg = int(opts.pop("gyro_bandwidth", 0))
    bwp = str(opts.pop("acc_bwp", "normal")).lower()
    if reg not in BMI088_GYRO:
        raise UsageError(f"BMI088 gyro_bandwidth must be a GYRO_BANDWIDTH register value 0..7, got {reg}")
    if bwp not in BMI088_ACCEL_1600:
        raise UsageError(f"BMI088 acc_bwp must be 'normal' or 'osr4', got {bwp!r}")
    g_odr, g_bw = BMI088_GYRO[reg]
    acc = ChipChannel(1600.0, 2, BMI088_ACCEL_1600[bwp])
    return FrontEnd("bmi088", acc, ChipChannel(g_odr, 2, g_bw), source=(
        "Bosch BMI088 datasheet BST-BMI088-DS001: gyro GYRO_BANDWIDTH (register 0x10) value "
        f"{reg} = ODR {g_odr:g} Hz, filter bandwidth {g_bw:g} Hz; accelerometer ODR 1600 Hz with acc_bwp "
        f"{bwp} = {BMI088_ACCEL_1600[bwp]:g} Hz -3 dB (normal 280 Hz, OSR4 145 Hz); the filter order is not "
        "published: 2-pole Butterworth assumed"))


FRONT_ENDS = {"icm-42688-p": _icm42688, "bmi088": _bmi088}


def front_end(name: str, options: dict[str, Any] | None = None, mode: str = "integrate") -> FrontEnd | None:
    """The front end called ``name`` ("none" -> None: today's ideal interval averages) with the
    preset's ``options`` (ICM-42688-P: odr_hz, ui_bw_div, ui_order; BMI088: gyro_bandwidth,
    acc_bwp) and the host's ``mode`` ("integrate" or "sample")."""
    if name in ("none", "", None):
        if options:
            raise UsageError("front end options given without a front end (--front-end NAME)")
        return None
    if name not in FRONT_ENDS:
        raise UsageError(f"unknown front end {name!r} (known: none, {', '.join(FRONT_ENDS)})")
    opts = dict(options or {})
    try:
        fe = FRONT_ENDS[name](opts)
    except (TypeError, ValueError) as err:
        raise UsageError(f"bad front end option for {name}: {err}") from err
    if opts:
        raise UsageError(f"unknown front end option(s) for {name}: {', '.join(sorted(opts))}")
    return replace(fe, mode=mode)


# ----------------------------------------------------------------------------- closed form
def chain_response(f_hz: Any, channel: ChipChannel | None, out_rate_hz: float, mode: str = "integrate") -> Array:
    """Complex response of the chain from a continuous tone exp(i 2π f t) to the output sample at
    the output instant (phase relative to that instant). ``channel`` None: the ideal integrating
    sensor (the average over the output interval)."""
    f = np.asarray(f_hz, dtype=float)
    if channel is None:
        T = 1.0 / out_rate_hz
        return np.sinc(f * T) * np.exp(-1j * np.pi * f * T)
    d = 1.0 / channel.odr_hz
    R = int(round(channel.odr_hz / out_rate_hz))
    H = np.sinc(f * d) * np.exp(-1j * np.pi * f * d)  # the ODR sample: average over its period
    z1 = np.exp(-2j * np.pi * f * d)  # one ODR period of delay
    for b0, b1, b2, _a0, a1, a2 in channel.sos():
        H = H * (b0 + b1 * z1 + b2 * z1 * z1) / (1.0 + a1 * z1 + a2 * z1 * z1)
    if mode == "integrate":  # trapezoid over the R ODR periods ending at the output instant
        taps = np.full(R + 1, 1.0)
        taps[0] = taps[-1] = 0.5
        k = np.arange(R + 1)
        H = H * (np.exp(-2j * np.pi * f[..., None] * d * k) @ taps[::-1]) / R
    return H


def alias_hz(f_hz: Any, out_rate_hz: float) -> Array:
    """Where a tone at f appears in a sequence sampled at out_rate_hz (0 .. out_rate/2)."""
    f = np.asarray(f_hz, dtype=float)
    return np.abs(f - np.round(f / out_rate_hz) * out_rate_hz)


# ----------------------------------------------------------------------------- truth inside an interval
def subinterval_matrix(R: int) -> Array:
    """(R, 4): row m maps the values at the four Lobatto nodes of an interval (start, two interior,
    end) to the average over its m-th of R equal sub-intervals of the cubic through them. The rows
    average to the Lobatto weights / 2 (the interval's own average is kept exactly)."""
    x = (LOB_X + 1.0) / 2.0  # nodes on [0, 1]
    M = np.empty((R, 4))
    edges = np.arange(R + 1) / R
    for q in range(4):
        others = [x[j] for j in range(4) if j != q]
        basis = np.polynomial.Polynomial.fromroots(others) / np.prod([x[q] - o for o in others])
        prim = basis.integ()
        M[:, q] = (prim(edges[1:]) - prim(edges[:-1])) * R
    return M


@dataclass
class ChannelCarry:
    """The state between chunks of one sensor's chain: filter states (S, 2, 3), the last ODR
    sample (3,) and whether a segment has started."""

    zi: Array
    last: Array = field(default_factory=lambda: np.zeros(3))
    started: bool = False


class FrontEndChannel:
    """One sensor (accelerometer or gyro) through its chip chain at output rate ``out_rate_hz``."""

    def __init__(self, channel: ChipChannel, out_rate_hz: float, mode: str, ratio: int) -> None:
        self.channel = channel
        self.mode = mode
        self.R = ratio
        self.sos = channel.sos()
        self.M = np.ascontiguousarray(subinterval_matrix(ratio))
        self.dt_s = 1.0 / out_rate_hz
        # the settled state of each section for a unit constant input (direct form II transposed)
        from scipy.signal import sosfilt_zi

        self.zi_unit = np.ascontiguousarray(sosfilt_zi(self.sos)) if channel.order else np.zeros((1, 2))

    def initial_carry(self) -> ChannelCarry:
        return ChannelCarry(np.zeros((len(self.sos), 2, 3)))

    def apply(self, nodes: tuple[Array, Array, Array], extra: Array | None, carry: ChannelCarry
              ) -> tuple[Array, ChannelCarry]:
        """Outputs (n, 3) (average rate over each output interval as the host reads it) from the
        truth at the Lobatto nodes of each interval, ``nodes`` = (start (n, 3), interior (2n, 3)
        in interval order, end (n, 3)), plus ``extra`` (n·R, 3) ODR-period averages (vibration
        lines; None: none). The carry is updated in place and returned."""
        start, interior, end = (np.ascontiguousarray(x, dtype=float) for x in nodes)
        n = start.shape[0]
        out = np.empty((n, 3))
        if n == 0:
            return out, carry
        ex = np.zeros((0, 3)) if extra is None else np.ascontiguousarray(extra, dtype=float)
        if not carry.started:
            x0 = start[0] + (ex[0] if len(ex) else 0.0)
            carry.zi[:] = self.zi_unit[:, :, None] * x0[None, None, :]
            carry.last[:] = x0
            carry.started = True
        _chain_rows(start, interior, end, self.M, ex, self.sos, carry.zi, carry.last, self.mode == "integrate", out)
        return out, carry


@kernel
def _chain_rows(start, interior, end, M, extra, sos, zi, last, integrate, out):  # pragma: no cover - compiled
    """Per axis and output interval k: ODR values x = M @ (start[k], interior[2k], interior[2k+1],
    end[k]) (+ extra rows), the cascade of
    biquads (direct form II transposed, states zi (S, 2, 3)), then the newest value or the
    trapezoid. The filter states live in locals for the whole chunk (one axis at a time)."""
    R = M.shape[0]
    S = sos.shape[0]
    have_extra = extra.shape[0] > 0
    z = np.empty((S, 2))
    for c in range(3):
        for s in range(S):
            z[s, 0], z[s, 1] = zi[s, 0, c], zi[s, 1, c]
        prev = last[c]
        for k in range(start.shape[0]):
            n0, n1, n2, n3 = start[k, c], interior[2 * k, c], interior[2 * k + 1, c], end[k, c]
            acc = 0.5 * prev
            y = prev
            for m in range(R):
                x = M[m, 0] * n0 + M[m, 1] * n1 + M[m, 2] * n2 + M[m, 3] * n3
                if have_extra:
                    x += extra[k * R + m, c]
                for s in range(S):
                    y = sos[s, 0] * x + z[s, 0]
                    z[s, 0] = sos[s, 1] * x - sos[s, 4] * y + z[s, 1]
                    z[s, 1] = sos[s, 2] * x - sos[s, 5] * y
                    x = y
                acc += y if m < R - 1 else 0.5 * y
            prev = y
            out[k, c] = acc / R if integrate else y
        last[c] = prev
        for s in range(S):
            zi[s, 0, c], zi[s, 1, c] = z[s, 0], z[s, 1]


__all__ = ["ChipChannel", "FrontEnd", "FrontEndChannel", "ChannelCarry", "FRONT_ENDS", "MODES", "front_end",
           "chain_response", "alias_hz", "subinterval_matrix", "ICM42688_ODRS", "BMI088_GYRO"]
