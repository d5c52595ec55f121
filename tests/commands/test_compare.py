"""``agisim-replay compare``: known biases come back, the JSON is stable, errors are one line.

The logs are DataFlash files written by the DataFlash test's writer: a rocking vehicle that
climbs 10 m, with an IMU that records the motion's analytic rate and specific force plus a
bias the test chooses.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("pymavlink")
from agisim_replay.cli import main
from agisim_replay.commands.compare import compare_log
from agisim_replay.errors import UsageError

from test_dataflash import rocking_log

GYRO_BIAS = (0.01, -0.02, 0.005)  # rad/s
ACCEL_BIAS = (0.3, -0.1, 0.2)  # m/s²


@pytest.fixture(scope="module")
def biased_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return rocking_log(tmp_path_factory.mktemp("cmp") / "biased.bin", duration_s=40.0, trim=(0.03, -0.01),
                       gyro_bias=GYRO_BIAS, accel_bias=ACCEL_BIAS)


def test_biases_and_correlation_come_back(biased_log: Path) -> None:
    result, al = compare_log(str(biased_log))
    # rocking and climbing 8..24 s after the start (boot 108..124 s) is air, the rest ground;
    # the sin² envelope takes ~1 s to reach the 0.05 rad/s rate threshold, and 1 s either side
    # of the change is left out
    air_t = al.t_s[al.air]
    assert 108.0 < air_t.min() < 111.5 and 120.5 < air_t.max() < 124.0
    assert result["samples"]["air"] > 500 and result["samples"]["ground"] > 800  # 50 Hz IMU
    for where in ("air", "ground"):
        for j, ax in enumerate("xyz"):
            g = result["gyro"][where][ax]
            a = result["accel"][where][ax]
            # 10 Hz attitude in 0.01 deg steps: the simulated rate is good to ~1e-3 rad/s, the
            # specific force to ~2e-3 m/s² (tilt quantisation x g); the log's IMU went through
            # the 20 Hz INS filter, which compare models on the simulated side
            assert g["bias"] == pytest.approx(GYRO_BIAS[j], abs=2e-3), (where, ax, g)
            assert a["bias"] == pytest.approx(ACCEL_BIAS[j], abs=1e-2), (where, ax, a)
            assert g["rms"] < 5e-3 and a["rms"] < 2e-2
    # the rocking (up to 0.5 rad/s, three axes) dominates the residual: near-unit correlation
    for ax in "xyz":
        assert result["gyro"]["air"][ax]["corr"] > 0.999
    assert result["vehicle_lpf_hz"] == {"gyro": 20.0, "accel": 20.0}
    assert len(al.t_s) == len(al.gyro_rec) == len(al.acc_sim)


def test_ignoring_the_trim_shows_as_accelerometer_bias(biased_log: Path, tmp_path: Path) -> None:
    # the same IMU against an untrimmed attitude: 0.03 rad of roll trim tilts g by 0.03 * 9.8
    # = 0.29 m/s² into y; the trimmed comparison above does not see it
    log = rocking_log(tmp_path / "trim.bin", duration_s=20.0, trim=(0.03, 0.0))
    data = log.read_bytes().replace(b"AHRS_TRIM_X", b"AHRS_TRIM_Q")
    untrimmed = tmp_path / "untrimmed.bin"
    untrimmed.write_bytes(data)
    res_ok, _ = compare_log(str(log))
    res_bad, _ = compare_log(str(untrimmed))
    assert abs(res_ok["accel"]["ground"]["y"]["bias"]) < 0.02
    assert res_bad["accel"]["ground"]["y"]["bias"] == pytest.approx(-9.8 * 0.03, abs=0.03)


def test_cli_json_is_stable_and_plot_is_a_png(biased_log: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "cmp.png"
    assert main(["compare", str(biased_log), "--json", "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    for kind in ("gyro", "accel"):
        assert set(out[kind]) == {"air", "ground"}
        for where in ("air", "ground"):
            assert set(out[kind][where]) == {"x", "y", "z"}
            for ax in "xyz":
                extra = {"psd_db"} if where == "air" else set()
                assert set(out[kind][where][ax]) == {"bias", "rms", "corr", "n"} | extra
    for key in ("log", "imu", "lowpass_hz", "vehicle_lpf_hz", "sim_rate_hz", "samples", "offset_m", "hover"):
        assert key in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "cmp.png.partial").exists()
    # text output names every statistic
    assert main(["compare", str(biased_log)]) == 0
    text = capsys.readouterr().out
    assert text.count("corr") == 12


def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    png = tmp_path / "x.png"
    assert main(["compare", str(empty), "--plot", str(png)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("agisim-replay: error:")
    assert not png.exists()
    log = rocking_log(tmp_path / "ok.bin", duration_s=5.0)
    assert main(["compare", str(log), "--imu", "IMU9"]) == 2
    assert "IMU9" in capsys.readouterr().err
    assert main(["compare", str(log), "--plot", str(tmp_path / "x.jpg")]) == 2
    with pytest.raises(UsageError):
        compare_log("synthetic:static")


def test_aligned_series_export_reproduces_the_statistics(biased_log: Path, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    import numpy as np

    from agisim_replay.commands.compare import ALIGNED_COLUMNS

    out_csv = tmp_path / "aligned.csv"
    assert main(["compare", str(biased_log), "--json", "--out", str(out_csv)]) == 0
    res = json.loads(capsys.readouterr().out)
    with open(out_csv) as fh:
        assert fh.readline().strip().split(",") == ALIGNED_COLUMNS
    d = np.genfromtxt(out_csv, delimiter=",", names=True)
    air = d["air"] == 1
    assert int(air.sum()) == res["samples"]["air"]
    for kind in ("gyro", "accel"):
        for ax in "xyz":
            diff = d[f"{kind}_rec_{ax}"][air] - d[f"{kind}_sim_{ax}"][air]
            st = res[kind]["air"][ax]
            assert diff.mean() == pytest.approx(st["bias"], rel=1e-12, abs=1e-15)
            assert np.sqrt(np.mean((diff - diff.mean()) ** 2)) == pytest.approx(st["rms"], rel=1e-9)
    # the injected biases come back from the exported series alone
    assert np.mean(d["gyro_rec_x"][air] - d["gyro_sim_x"][air]) == pytest.approx(GYRO_BIAS[0], abs=2e-3)
    assert main(["compare", str(biased_log), "--out", str(out_csv)]) == 2  # never overwritten


# ---------------------------------------------------------------- gaps and short overlaps
from agisim_replay.commands.compare import statistics  # noqa: E402
from agisim_replay.errors import SourceError  # noqa: E402

from helpers.logedit import (  # noqa: E402
    dataflash_index,
    dataflash_select,
    dataflash_time_us,
    shift_times,
)

GAP_S = 628.0  # the gap of the real log in issue 13 (2.6 Hz instead of 25 Hz)
BOOT_S = 100.0  # rocking_log's boot time of its first sample


def _shifted(path: Path, out: Path, names: set[str] | None, from_s: float, delta_s: float) -> Path:
    """A copy of a DataFlash log whose messages (of ``names``, or all but PARM) at or after
    boot time ``from_s`` are moved by ``delta_s``."""
    data = path.read_bytes()
    fields = [(o + 3, "<Q") for o, _, name, timed in dataflash_index(path)
              if timed and name != "PARM" and (names is None or name in names)
              and dataflash_time_us(data, o) >= from_s * 1e6]
    out.write_bytes(bytes(shift_times(data, fields, int(round(delta_s * 1e6)))))
    return out


def _concat(a: Any, b: Any) -> Any:
    from agisim_replay.commands.compare import Aligned

    return Aligned(*(np.concatenate([getattr(a, f), getattr(b, f)]) for f in Aligned.__dataclass_fields__))


def test_a_gap_leaves_rates_filters_and_results_those_of_the_segments(tmp_path: Path) -> None:
    whole = rocking_log(tmp_path / "whole.bin", duration_s=40.0, gyro_bias=GYRO_BIAS, accel_bias=ACCEL_BIAS)
    cut_s = BOOT_S + 16.0  # in the middle of the rocking (8..24 s after the start): air on both sides
    gappy = _shifted(whole, tmp_path / "gappy.bin", None, cut_s, GAP_S)
    data, index = gappy.read_bytes(), dataflash_index(gappy)
    first = tmp_path / "first.bin"
    first.write_bytes(dataflash_select(data, index, lambda name, t: t is None or name == "PARM" or t < cut_s * 1e6))
    # the replay of the gappy log starts its second segment at the second ATT after the gap (the
    # first one's NKF1/POS bracket spans the gap), so the second log starts there as well
    t2_us = (cut_s + GAP_S) * 1e6
    second = tmp_path / "second.bin"
    second.write_bytes(dataflash_select(data, index, lambda name, t: t is None or name == "PARM"
                                or t >= t2_us + (5e4 if name == "ATT" else 0.0)))
    res, al = compare_log(str(gappy))
    res1, al1 = compare_log(str(first))
    res2, al2 = compare_log(str(second))
    # the rate is the recorded IMU's (50 Hz), not (n - 1) / span over the gap (~3 Hz), and so
    # the 5 Hz low-pass is not capped
    assert res["recorded_rate_hz"] == pytest.approx(50.0, rel=1e-6) and res["lowpass_hz"] == 5.0
    assert res1["recorded_rate_hz"] == pytest.approx(50.0, rel=1e-6)
    # every sample of the gappy log's comparison is the one of its own segment alone: filters and
    # windows never reach across the gap
    both = _concat(al1, al2)
    for f in ("t_s", "gyro_rec", "acc_rec", "air", "ground"):
        np.testing.assert_array_equal(getattr(al, f), getattr(both, f), err_msg=f)
    # the same computation, differing in float rounding only (~1e-12: each file's own epoch)
    for f in ("gyro_sim", "acc_sim"):
        np.testing.assert_allclose(getattr(al, f), getattr(both, f), rtol=0, atol=1e-10, err_msg=f)
    st, st2 = statistics(al), statistics(both)
    for kind in ("gyro", "accel"):
        for where in ("air", "ground"):
            for ax in "xyz":
                a, b = st[kind][where][ax], st2[kind][where][ax]
                assert a["n"] == b["n"] and a["corr"] == pytest.approx(b["corr"], abs=1e-9)
                assert a["bias"] == pytest.approx(b["bias"], abs=1e-10) and a["rms"] == pytest.approx(b["rms"], abs=1e-10)
    assert res["samples"]["air"] == res1["samples"]["air"] + res2["samples"]["air"] > 500
    for j, ax in enumerate("xyz"):
        assert res["gyro"]["air"][ax]["bias"] == pytest.approx(GYRO_BIAS[j], abs=2e-3)
        assert res["gyro"]["air"][ax]["corr"] > 0.999


def test_an_imu_logged_in_short_bursts_compares(tmp_path: Path) -> None:
    # every stretch of the recorded IMU is 1.2 s, shorter than the 2 s air/ground window (the
    # moving mean once returned the window's length for such inputs: a traceback)
    log = rocking_log(tmp_path / "whole.bin", duration_s=30.0, gyro_bias=GYRO_BIAS)
    data, index = log.read_bytes(), dataflash_index(log)
    bursts = tmp_path / "bursts.bin"
    bursts.write_bytes(dataflash_select(data, index, lambda name, t: name != "IMU" or (t / 1e6 - BOOT_S) % 3.0 < 1.2))
    res, al = compare_log(str(bursts))
    assert res["recorded_rate_hz"] == pytest.approx(50.0, rel=1e-6)
    steps = np.diff(al.t_s)
    assert steps.max() > 1.7 and np.median(steps) == pytest.approx(0.02)
    # no air stretch survives (each is < 2 s); the ground biases still come back
    assert res["samples"]["air"] == 0 and res["samples"]["ground"] > 200
    for j, ax in enumerate("xyz"):
        assert res["gyro"]["ground"][ax]["bias"] == pytest.approx(GYRO_BIAS[j], abs=2e-3)
    json.dumps(res, allow_nan=False)


@pytest.mark.parametrize("shift_s,words", [
    (38.1, r"only 1\.\d\d s of the recorded IMU IMU\[0\] overlaps the replayed navigation "
           r"\(compare needs at least 2 s\)"),
    (39.6, r"only 0\.\d\d s of the recorded IMU IMU\[0\] overlaps"),
    (100.0, r"the recorded IMU IMU\[0\] \(t = 200\.200 to \d+\.\d+ s\) does not overlap the replayed "
            r"navigation \(t = 100\.\d+ to 139\.\d+ s\)"),
])
def test_short_or_no_overlap_is_a_one_line_refusal(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                  shift_s: float, words: str) -> None:
    log = rocking_log(tmp_path / "log.bin", duration_s=40.0)  # nav 100.0..139.9 s, IMU 100.2..139.8 s
    late = _shifted(log, tmp_path / "late.bin", {"IMU"}, 0.0, shift_s)
    with pytest.raises(SourceError, match=words):
        compare_log(str(late))
    assert main(["compare", str(late), "--json"]) == 1
    io = capsys.readouterr()
    assert io.out == "" and len(io.err.strip().splitlines()) == 1


def test_a_log_all_on_the_ground_gives_null_air_statistics(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    log = rocking_log(tmp_path / "ground.bin", duration_s=7.0)  # the rocking starts at 8 s
    assert main(["compare", str(log), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["samples"]["air"] == 0 and out["samples"]["ground"] > 200
    for kind in ("gyro", "accel"):
        # no air: no PSD distance either (psd_db, issue 19)
        assert all(out[kind]["air"][ax] == {"bias": None, "rms": None, "corr": None, "n": 0, "psd_db": None}
                   for ax in "xyz")
    # at rest the simulated gyro is the constant earth rate: no correlation to speak of
    assert all(out["gyro"]["ground"][ax]["corr"] is None for ax in "xyz")


SHARED_HOVER = Path(__file__).resolve().parents[2] / ".." / "shared" / "logs" / "copter_real_ap36dev_hover.bin"


@pytest.mark.shared_logs
@pytest.mark.skipif(not SHARED_HOVER.is_file(), reason=f"shared log {SHARED_HOVER} not found")
def test_a_real_log_made_gappy_compares_like_its_segments(tmp_path: Path) -> None:
    """The real copter hover log with its second half moved 628 s later (the gap of issue 13)."""
    data, index = SHARED_HOVER.read_bytes(), dataflash_index(SHARED_HOVER)
    imu_t = [dataflash_time_us(data, o) for o, _, name, timed in index if timed and name == "IMU"]
    cut_us = 0.5 * (imu_t[0] + imu_t[-1])
    gappy = _shifted(SHARED_HOVER, tmp_path / "gappy.bin", None, cut_us / 1e6, GAP_S)
    gdata, gindex = gappy.read_bytes(), dataflash_index(gappy)
    first = tmp_path / "first.bin"
    first.write_bytes(dataflash_select(gdata, gindex, lambda name, t: t is None or name == "PARM" or t < cut_us))
    second = tmp_path / "second.bin"
    second.write_bytes(dataflash_select(gdata, gindex, lambda name, t: t is None or name == "PARM"
                                        or t >= cut_us + GAP_S * 1e6))
    res, al = compare_log(str(gappy))
    _, al1 = compare_log(str(first))
    _, al2 = compare_log(str(second))
    # 25 Hz IMU (README); (n - 1) / span over the 628 s gap would be ~7 Hz and cap the low-pass
    assert res["recorded_rate_hz"] == pytest.approx(25.0, rel=1e-3) and res["lowpass_hz"] == 5.0
    # the first segment is sample for sample the first half alone
    in1 = al.t_s <= al1.t_s[-1]
    for f in ("t_s", "gyro_rec", "gyro_sim", "acc_rec", "acc_sim", "air", "ground"):
        np.testing.assert_array_equal(getattr(al, f)[in1], getattr(al1, f), err_msg=f)
    # the second too, but for where its fit starts (the replay drops the first attitude
    # instant after the gap, whose EKF bracket spans it): 2 s in, within 1e-3 rad/s
    common, i, j = np.intersect1d(al.t_s, al2.t_s, return_indices=True)
    far = (common > al2.t_s[0] + 2.0) & (common < al2.t_s[-1] - 2.0)
    assert far.sum() > 0.9 * len(al2.t_s)
    np.testing.assert_allclose(al.gyro_sim[i][far], al2.gyro_sim[j][far], rtol=0, atol=1e-3)
    np.testing.assert_array_equal(al.air[i][far], al2.air[j][far])
    for ax in "xyz":  # measured 0.9983 / 0.9994 / 0.9961 (0.47 on z before the fix, per issue 13)
        assert res["gyro"]["air"][ax]["corr"] > 0.99
