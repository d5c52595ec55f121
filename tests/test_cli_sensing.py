"""The command line with vibration and a front end: ``--vibration psd:FILE.csv`` / ``fit`` /
``model:FILE.toml``, ``--front-end``, the config keys, one-line errors, and the run's record."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agisim_replay.cli import main


def _psd_csv(path: Path, level: float = 2e-3) -> Path:
    """Flat accelerometer PSD up to 90 Hz ((m/s²)²/Hz), none above; gyro 1e-6 (rad/s)²/Hz."""
    path.write_text("# flat to 90 Hz\nf_hz,accel_x,accel_y,accel_z,gyro_x,gyro_y,gyro_z\n"
                    f"0,{level},{level},{level},1e-6,1e-6,1e-6\n90,{level},{level},{level},1e-6,1e-6,1e-6\n"
                    "91,0,0,0,0,0,0\n")
    return path


def test_run_with_a_psd_file_and_a_front_end(tmp_path: Path) -> None:
    import csv

    psd = _psd_csv(tmp_path / "vib.csv")
    out = tmp_path / "o.csv"
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'vibration = "psd:{psd}"\nfront_end = "icm-42688-p"\nfront_end_mode = "sample"\n'
                   "[front_end_options]\nodr_hz = 2000\n")
    assert main(["synthetic:static?duration=60", "--imu", "none", "--gimbal", "off", "--config", str(cfg),
                 "--out", str(out), "-q"]) == 0
    rows = list(csv.DictReader(out.open()))
    f = np.array([[float(r[f"f_{a}"]) for a in "xyz"] for r in rows])
    ft = np.array([[float(r[f"true_f_{a}"]) for a in "xyz"] for r in rows])
    # at rest the truth is constant; the output carries the vibration: 2e-3 (m/s²)²/Hz over
    # 0..90 Hz = 0.18 (m/s²)², shaped by the 2 kHz ODR's 500 Hz UI filter (~1 below 90 Hz)
    var = np.var(f - ft, axis=0)
    np.testing.assert_allclose(var, 0.18, rtol=0.1)
    assert np.ptp(ft[:, 2]) < 1e-9


def test_config_and_metadata_record_the_vibration(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    psd = _psd_csv(tmp_path / "vib.csv")
    out = tmp_path / "o.mcap"
    assert main(["synthetic:turn?duration=5", "--vibration", f"psd:{psd}", "--front-end", "bmi088",
                 "--front-end-opt", "gyro_bandwidth=1", "--out", str(out), "-q"]) == 0
    with out.open("rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    config = json.loads(meta["agisim-replay"]["config"])
    assert config["vibration"] == f"psd:{psd}" and config["front_end"] == "bmi088"
    assert config["front_end_options"] == {"gyro_bandwidth": 1}


@pytest.mark.parametrize(("args", "code", "msg"), [
    (["--vibration", "psd:/nonexistent.csv"], 2, "not found"),
    (["--vibration", "wobble"], 2, "unknown vibration"),
    (["--front-end", "icm-42688-p", "--imu-rate", "300"], 2, "whole multiple"),
    (["--front-end", "icm-42688-p", "--kinematics", "paper"], 2, "kinematics 'exact'"),
    (["--front-end", "icm-42688-p", "--gimbal", "stabilize"], 2, "closed-loop"),
    (["--vibration", "fit"], 2, "recorded IMU"),
    (["--front-end-opt", "odr_hz=1000"], 2, "without a front end"),
])
def test_bad_sensing_options_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str],
                                                code: int, msg: str) -> None:
    out = tmp_path / "o.csv"
    assert main(["synthetic:turn?duration=2", *args, "--out", str(out)]) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0], err
    assert not out.exists()


def test_fit_from_a_log_writes_a_model_that_replays(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``compare --vibration fit --vibration-out`` on a DataFlash log whose IMU shakes with a known
    white vibration; the model replays (``model:FILE.toml``) to the same statistics, and a run
    with ``--vibration fit`` fits the same log itself."""
    pytest.importorskip("pymavlink")
    from test_dataflash import rocking_log

    log = rocking_log(tmp_path / "shaky.bin", duration_s=60.0, imu_hz=50.0)
    model = tmp_path / "vib.toml"
    assert main(["compare", str(log), "--json", "--vibration", "fit", "--vibration-out", str(model)]) == 0
    fit = json.loads(capsys.readouterr().out)
    assert model.is_file() and fit["vibration"]["spec"] == "fit"
    assert main(["compare", str(log), "--json", "--vibration", f"model:{model}"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["accel"]["air"] == fit["accel"]["air"] and again["hover"] == fit["hover"]
    assert main(["compare", str(log), "--vibration-out", str(tmp_path / "x.toml")]) == 2
    out = tmp_path / "run.csv"
    assert main([str(log), "--vibration", "fit", "--imu", "none", "--gimbal", "off", "--out", str(out), "-q"]) == 0
    assert out.stat().st_size > 0


def test_a_log_too_slow_for_the_vibration_band(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """An IMU logged at 4 Hz (Nyquist 2 Hz) has no band above 2 Hz: compare reports no band
    statistics (None) rather than failing, and ``--vibration fit`` is refused in one line."""
    pytest.importorskip("pymavlink")
    from test_dataflash import rocking_log

    log = rocking_log(tmp_path / "slow.bin", duration_s=40.0, imu_hz=4.0)
    assert main(["compare", str(log), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert all(out["accel"]["air"][ax]["psd_db"] is None for ax in "xyz")
    assert all(out["hover"][ax]["band_rms_rec"] is None for ax in "xy") or out["hover"]["n"] == 0
    assert main(["compare", str(log), "--vibration", "fit"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no band above 2 Hz" in err[0], err
