"""The command line teaches: help from the registries, no silent prefixes, "did you mean",
``list imu PRESET`` in SI and datasheet units, ``--imu-opt`` in datasheet units, summary lines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agisim_replay.cli import SUBCOMMANDS, main
from agisim_replay.core.imu_presets import PRESETS
from agisim_replay.plugins import GIMBALS, SINKS, SOURCES


def test_help_lists_everything_with_examples(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for name in [*SUBCOMMANDS, *SOURCES, *SINKS, *GIMBALS, *PRESETS]:
        assert f"\n  {name} " in text, name
    assert text.count("e.g. ") >= len(SUBCOMMANDS) + len(GIMBALS)
    assert "point:32.0,52.04,0" in text and "stabilize" in text


@pytest.mark.parametrize("argv,hint", [
    (["synthetic:turn", "--imu-rat", "400", "--out", "null:"], "did you mean '--imu-rate'?"),
    (["synthetic:turn", "--out", "null:", "--gimbal", "stabilise"], "did you mean 'stabilize'?"),
    (["synthetic:turn", "--out", "null:", "--imu", "tactcal"], "did you mean 'tactical'?"),
    (["synthetic:turn", "--out", "null:", "--imu-opt", "gyro_awr=1e-5"], "did you mean 'gyro_arw'?"),
    (["synthetic:trun", "--out", "null:"], "did you mean 'turn'?"),
    (["run", "synthetic:turn", "--out", "x.csv"], "'run' is not a subcommand"),
    (["list", "imus"], "did you mean 'imu'?"),
])
def test_misspellings_are_errors_with_a_hint(argv: list[str], hint: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2  # a prefix such as --imu-rat is never taken for --imu-rate
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("agisim-replay: error:") and hint in err[0], err


def test_list_imu_preset_prints_si_and_datasheet_units(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list", "imu", "tactical"]) == 0
    text = capsys.readouterr().out
    assert "Analog Devices ADIS16495-2" in text
    rows = {line.split()[0]: line.split() for line in text.splitlines()[3:] if line.strip()}
    # the datasheet's own figures come back in its units (ADIS16495-2: 0.09 °/√h, 0.8 °/h, 3.2 µg, 0.008 m/s/√h)
    assert rows["gyro_arw"][3:5] == ["0.09", "deg/sqrt(h)"]
    assert rows["gyro_bi_sd"][3:5] == ["0.8", "deg/h"]
    assert rows["accel_bi_sd"][3:5] == ["3.2", "ug"]
    assert rows["accel_vrw"][3:5] == ["0.008", "m/s/sqrt(h)"]
    assert float(rows["gyro_arw"][1]) == pytest.approx(math.radians(0.09) / 60.0, rel=1e-5)


def test_list_prints_the_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list"]) == 0
    text = capsys.readouterr().out
    assert "defaults:" in text and "imu_rate_hz    200.0" in text and "duration=60" in text


@pytest.mark.parametrize("text,si", [
    ("0.15deg/sqrt(h)", math.radians(0.15) / 60.0),
    ("3deg/h", math.radians(3.0) / 3600.0),
    ("100ug", 100e-6 * 9.80665),
    ("0.05m/s/sqrt(h)", 0.05 / 60.0),
    ("70 ug/sqrt(Hz)", 70e-6 * 9.80665),
    ("16 g", 16 * 9.80665),
])
def test_datasheet_units_convert_to_si(text: str, si: float) -> None:
    from agisim_replay.units import IMU_UNITS, to_si

    name = {"deg/sqrt(h)": "gyro_arw", "deg/h": "gyro_bi_sd", "ug": "accel_bi_sd", "m/s/sqrt(h)": "accel_vrw",
            "ug/sqrt(Hz)": "accel_vrw", "g": "accel_range_mps2"}[text.lstrip("0123456789. ")]
    assert name in IMU_UNITS
    assert to_si(name, text) == pytest.approx(si, rel=1e-12)


def test_imu_opt_in_datasheet_units_is_the_same_run(tmp_path) -> None:
    from agisim_replay.pipeline import simulate

    a = simulate("synthetic:static?duration=2", imu="none", gimbal="off", seed=3,
                 imu_options={"gyro_arw": "0.15deg/sqrt(h)", "accel_bi_sd": "100ug"})
    b = simulate("synthetic:static?duration=2", imu="none", gimbal="off", seed=3,
                 imu_options={"gyro_arw": math.radians(0.15) / 60.0, "accel_bi_sd": 100e-6 * 9.80665})
    np.testing.assert_allclose(a.meas.omega_ibI_bI, b.meas.omega_ibI_bI, rtol=1e-12, atol=0)
    np.testing.assert_allclose(a.meas.f_ibI_bI, b.meas.f_ibI_bI, rtol=1e-12, atol=0)


def test_wrong_unit_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["synthetic:static?duration=1", "--out", "null:", "--imu-opt", "gyro_arw=3m/s"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "gyro_arw" in err[0] and "deg/sqrt(h)" in err[0]


def test_every_output_gets_a_summary_line(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    csv, npz = tmp_path / "a.csv", tmp_path / "a.npz"
    assert main(["synthetic:turn?duration=3", "--out", str(csv), "--out", str(npz), "--out", "null:"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("agisim-replay: ")]
    for target, what in ((csv, "CSV table"), (npz, "NumPy arrays"), ("null:", "discarded")):
        line = [ln for ln in err if ln.startswith(f"agisim-replay: {target}: {what}, 600 samples at 200 Hz")]
        assert line and "t = 0.000–3.000 s (3.0 s)" in line[0], err
    assert main(["synthetic:turn?duration=3", "--out", str(tmp_path / "q.csv"), "--quiet"]) == 0
    assert "samples" not in capsys.readouterr().err


def test_synthetic_motions_default_to_60_s() -> None:
    from agisim_replay.plugins import make_source

    for motion in ("static", "straight", "turn"):
        assert make_source(f"synthetic:{motion}", {}).duration_hint_s() == 60.0
