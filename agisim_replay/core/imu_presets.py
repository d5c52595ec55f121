"""IMU error presets. Each carries the figures it came from (``source``).

Unit conversions used: °/√h -> rad/s^0.5: × (π/180)/60; m/s/√h -> m/s^1.5: ÷ 60;
µg/√Hz -> m/s^1.5: × 9.80665e-6; °/h -> rad/s: × π/180/3600; µg -> m/s²: × 9.80665e-6.
"Bias instability" figures are used as the SD of a first-order Gauss–Markov bias with the
stated correlation time.
"""

from __future__ import annotations

import math

from ..errors import UsageError, did_you_mean
from .imu_errors import ImuErrorParams

G0 = 9.80665
DEG = math.pi / 180.0


def _dph(x: float) -> float:  # °/h -> rad/s
    return x * DEG / 3600.0


def _arw(x: float) -> float:  # °/√h -> rad/s^0.5
    return x * DEG / 60.0


PRESETS: dict[str, ImuErrorParams] = {
    "none": ImuErrorParams(source="error-free"),
    "paper-table2": ImuErrorParams(
        b_a=[0.009, -0.013, 0.008],
        b_g=[-0.175e-3, 0.252e-3, 0.155e-3],
        accel_vrw=7.845e-4,
        gyro_arw=2.327e-6,
        random_matrices={"M_a": (5e-3, "full"), "M_g": (3e-3, "upper"), "G_g": (1e-5, "full")},
        source="AGISim paper Table 2 (M_a = 5e-3·rand(3,3), M_g = 3e-3·triu(rand(3,3)), "
        "G_g = 1e-5·rand(3,3), rand = uniform [0, 1) from the seed's 'matrices' stream)",
    ),
    "consumer-mems": ImuErrorParams(
        # TDK InvenSense ICM-42688-P datasheet (DS-000347): gyro rate noise density
        # 0.0028 °/s/√Hz, accel noise density 70 µg/√Hz, gyro ZRO tolerance ±0.5 °/s,
        # accel zero-g offset ±20 mg, sensitivity tolerance ±0.5 %, full scale ±2000 °/s and
        # ±16 g at 16 bits. Bias instability is not a datasheet figure: 5 °/h and 0.1 mg over
        # 100 s are typical Allan floors for this class (assumed).
        b_a_sd=20e-3 * G0 / 3.0,
        b_g_sd=0.5 * DEG / 3.0,
        M_a=[[0.005, 0, 0], [0, -0.004, 0], [0, 0, 0.003]],
        M_g=[[0.005, 0, 0], [0, 0.004, 0], [0, 0, -0.005]],
        accel_vrw=70e-6 * G0,
        gyro_arw=0.0028 * DEG,
        accel_bi_sd=0.1e-3 * G0,
        gyro_bi_sd=_dph(5.0),
        accel_lsb_mps2=16 * G0 / 32768,
        gyro_lsb_rps=2000 * DEG / 32768,
        accel_range_mps2=16 * G0,
        gyro_range_rps=2000 * DEG,
        source="TDK InvenSense ICM-42688-P datasheet DS-000347 (noise densities, offsets, "
        "sensitivity, ranges); bias instability assumed",
    ),
    "tactical": ImuErrorParams(
        # Analog Devices ADIS16495-2 datasheet: gyro in-run bias stability 0.8 °/h, angle random
        # walk 0.09 °/√h, range ±450 °/s; accel in-run bias stability 3.2 µg, velocity random
        # walk 0.008 m/s/√h, range ±8 g.
        accel_vrw=0.008 / 60.0,
        gyro_arw=_arw(0.09),
        accel_bi_sd=3.2e-6 * G0,
        gyro_bi_sd=_dph(0.8),
        accel_range_mps2=8 * G0,
        gyro_range_rps=450 * DEG,
        source="Analog Devices ADIS16495-2 datasheet (in-run bias stability, ARW, VRW, ranges)",
    ),
    "navigation": ImuErrorParams(
        # Honeywell HG9900 product sheet: gyro bias stability 0.003 °/h, ARW 0.002 °/√h,
        # accelerometer bias stability 25 µg. The accelerometer white noise is not on the
        # sheet: 10 µg/√Hz assumed for this class.
        accel_vrw=10e-6 * G0,
        gyro_arw=_arw(0.002),
        accel_bi_sd=25e-6 * G0,
        gyro_bi_sd=_dph(0.003),
        accel_bi_tau_s=3600.0,
        gyro_bi_tau_s=3600.0,
        source="Honeywell HG9900 product sheet (gyro bias stability and ARW, accel bias stability); "
        "accel white noise assumed",
    ),
}


def preset(name: str) -> ImuErrorParams:
    """The named preset (``none``, ``paper-table2``, ``consumer-mems``, ``tactical``, ``navigation``)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise UsageError(f"unknown IMU preset {name!r}{did_you_mean(name, PRESETS)} (known: {', '.join(PRESETS)})") from None
