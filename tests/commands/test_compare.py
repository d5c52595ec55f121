"""``agisim-replay compare``: known biases come back, the JSON is stable, errors are one line.

The logs are DataFlash files written by the DataFlash test's writer: a rocking vehicle that
climbs 10 m, with an IMU that records the motion's analytic rate and specific force plus a
bias the test chooses.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

pytest.importorskip("pymavlink")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "adapters" / "sources"))
from test_dataflash import rocking_log  # noqa: E402

from agisim_replay.cli import main  # noqa: E402
from agisim_replay.commands.compare import compare_log  # noqa: E402
from agisim_replay.errors import UsageError  # noqa: E402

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
                assert set(out[kind][where][ax]) == {"bias", "rms", "corr", "n"}
    for key in ("log", "imu", "lowpass_hz", "vehicle_lpf_hz", "sim_rate_hz", "samples", "offset_m"):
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
