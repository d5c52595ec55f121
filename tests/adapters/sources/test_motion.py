"""``motion:FILE.toml`` / ``.csv``: a scripted flight closes under strapdown integration, its
coordinated turns feel no side force, the CSV form is the TOML form, bad files are one-line errors.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[3]

from agisim_replay.core.trajectory import state_from_geodetic  # noqa: E402
from agisim_replay.errors import UsageError  # noqa: E402
from agisim_replay.plugins import make_source  # noqa: E402

from reference import ref_earth as E  # noqa: E402
from reference import strapdown as S  # noqa: E402

SURVEY = ROOT / "samples" / "survey.toml"
ZERO_ARMS = {"l_gPgT_gP": [0.0, 0.0, 0.0], "l_gTgR_gT": [0.0, 0.0, 0.0], "l_gRbI_gR": [0.0, 0.0, 0.0]}


def _ecef(lat: float, lon: float, h: float, v_n: np.ndarray, C_b_n: np.ndarray):
    C = E.C_n_e(lat, lon)
    return E.geodetic_to_ecef(lat, lon, h), C @ v_n, C @ C_b_n


def test_the_survey_closes_under_strapdown_integration() -> None:
    """The error-free 200 Hz IMU of samples/survey.toml (take-off, four legs with 180° turns,
    landing: 197 s), integrated open loop from the first sample (tests/reference/strapdown.py,
    RK4 in ECI with the continuous coning/sculling reconstruction), ends where the file itself
    says the flight is at that instant. Exact-mode increments integrate to rounding where the
    motion is smooth; the file's joins are C² (a jump in jerk only), where the reconstruction's
    O(h³) error per join stays far below the bounds (measured 3.7e-6 m, 2.0e-9 m/s, 3.0e-9 rad;
    with the IMU 0.14 m off the body origin, the default gimbal lever arms, 8.8e-7 m/s)."""
    from agisim_replay.pipeline import simulate

    ch = simulate(f"motion:{SURVEY}", gimbal="off", imu="none", imu_rate_hz=200.0, geometry=ZERO_ARMS)
    assert len(ch) == 39484
    p = ch.imu
    r0, v0, C0 = _ecef(p.lat_rad[0], p.lon_rad[0], p.h_m[0], p.v_n[0], p.C_b_n[0])
    r, v, C = S.integrate_eci_rk4(float(ch.dt_s[0]), ch.true.dtheta_ibI_bI[1:], ch.true.dv_ibI_bI[1:], r0, v0, C0,
                                  compensate=True)
    script = make_source(f"motion:{SURVEY}", {}).script
    t_end = np.array([ch.t_s[-1]])
    g = state_from_geodetic(t_end, *script.geodetic(t_end)).geodetic
    assert g is not None
    re, ve, Ce = _ecef(g.lat_rad[0], g.lon_rad[0], g.h_m[0], g.v_n[0], g.C_b_n[0])
    pos, vel = float(np.linalg.norm(r[-1] - re)), float(np.linalg.norm(v[-1] - ve))
    att = float(np.linalg.norm(E.so3_log(Ce.T @ C[-1])))
    print(f"\nsurvey closure after {ch.t_s[-1]:.1f} s: position {pos:.2e} m, velocity {vel:.2e} m/s, attitude {att:.2e} rad")
    assert pos < 1e-3 and vel < 1e-5 and att < 1e-7
    # the flight really happened: ~40 m up and back, legs reaching ~245 m north
    assert np.ptp(p.h_m) > 39.0
    north = (p.lat_rad - p.lat_rad[0]) * 6.37e6
    assert 240.0 < np.max(north) < 250.0


def test_a_coordinated_turn_feels_no_side_force(tmp_path: Path) -> None:
    """Fixed wing at 30 m/s turning at 10°/s: bank atan(V ω / g0) = 28.1°; the body y specific
    force is then zero but for the earth's rotation and transport rate (2 Ω V ~ 4e-3 m/s²) and
    the standard-vs-local gravity difference (g0 against ~9.806 here: 0.4 % of V ω = 0.02 m/s²)."""
    from agisim_replay.pipeline import simulate

    f = tmp_path / "turn.toml"
    f.write_text("[initial]\nlat_deg = 47.0\nlon_deg = 8.0\nh_m = 600.0\nspeed_mps = 30.0\nheading_deg = 90.0\n\n"
                 "[[segment]]\nduration_s = 5.0\n\n[[segment]]\nduration_s = 30.0\nturn_rate_dps = 10.0\n")
    ch = simulate(f"motion:{f}", gimbal="off", imu="none", imu_rate_hz=100.0, geometry=ZERO_ARMS)
    steady = (ch.t_s > 8.0) & (ch.t_s < 33.0)
    roll = np.degrees(ch.imu.rpy_rad[steady, 0])
    assert roll == pytest.approx(np.full(steady.sum(), math.degrees(math.atan(30.0 * math.radians(10.0) / 9.80665))),
                                 abs=1e-9)
    assert np.max(np.abs(ch.true.f_ibI_bI[steady, 1])) < 0.03
    # the turn's lift: |f| = g / cos(bank)
    assert np.mean(-ch.true.f_ibI_bI[steady, 2]) == pytest.approx(9.806 / math.cos(math.radians(28.1)), rel=2e-3)


def test_csv_form_is_the_toml_form(tmp_path: Path) -> None:
    import tomllib

    data = tomllib.loads(SURVEY.read_text())
    keys = sorted({k for seg in data["segment"] for k in seg} | set(data["initial"]))
    rows = [["kind", *keys], ["initial", *[str(data["initial"].get(k, "")) for k in keys]]]
    rows += [["segment", *[str(seg.get(k, "")) for k in keys]] for seg in data["segment"]]
    csv_path = tmp_path / "survey.csv"
    csv_path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    a = make_source(f"motion:{SURVEY}", {}).script
    b = make_source(f"motion:{csv_path}", {}).script
    t = np.linspace(0.0, a.t_end, 777)
    for x, y in zip(a.geodetic(t), b.geodetic(t), strict=True):
        for u, w in zip(x, y, strict=True):
            np.testing.assert_array_equal(u, w)


@pytest.mark.parametrize(("text", "match"), [
    ("[initial]\nfoo = 1\n[[segment]]\nduration_s = 1\n", "unknown key"),
    ("[initial]\n[[segment]]\nturn_rate_dps = 1\n", "duration_s must be > 0"),
    ("[initial]\n[[segment]]\nduration_s = 2\naccel_mps2 = 1\nspeed_mps = 3\n", "not both"),
    ("[initial]\nspeed_mps = 1\n[[segment]]\nduration_s = 5\naccel_mps2 = -1\n", "speed becomes negative"),
    ("[initial]\n[[segment]]\nduration_s = 2\nyaw_deg = 10\n", "attitude = 'level'"),
    ("[initial]\n", "at least one"),
    ("[initial]\n[[segment]]\nduration_s = 2\nwibble = 1\n", "segment 1: unknown key"),
    ("[initial]\nlat_deg = 95\n[[segment]]\nduration_s = 2\n", "lat_deg"),
    ("not toml [", "not valid TOML"),
])
def test_bad_motion_files_are_one_line_errors(tmp_path: Path, text: str, match: str) -> None:
    f = tmp_path / "m.toml"
    f.write_text(text)
    with pytest.raises(UsageError, match=match):
        make_source(f"motion:{f}", {})
    with pytest.raises(UsageError, match="not found"):
        make_source(f"motion:{tmp_path / 'none.toml'}", {})
