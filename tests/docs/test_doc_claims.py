"""Numbers and settings the docs state, reproduced (tests/docs/test_doc_commands.py runs the commands).

* every TOML block of README.md and docs/*.md is a configuration the tool accepts as it is;
* docs/examples/*.toml are shown verbatim where a doc quotes them;
* README's Table 4 (100 seeds on jsbsim:c310-paper) is what ``validate`` computes, to the digits printed;
* docs/gimbal-control.md's C310 stabilisation figures, and its travel-stop warning;
* docs/jsbsim.md's airborne example flies straight and level from a trim that holds.

The runs are deterministic (same source, config and seed give the same output), so a stated
figure must come back to the precision it is printed with: half a unit of its last digit.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

import numpy as np
import pytest

from helpers.doc_commands import PLACEHOLDERS, SHARED_LOGS

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _toml_blocks() -> list[tuple[str, int, str]]:
    out = []
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        for m in re.finditer(r"^```toml\n(.*?)^```", text, re.S | re.M):
            out.append((str(path.relative_to(ROOT)), text[: m.start()].count("\n") + 1, m.group(1)))
    return out


def _half_unit(text: str) -> float:
    """Half a unit of the last printed digit of a number written as ``text``."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return 0.5 * 10.0 ** -decimals


@pytest.mark.parametrize("doc,line,body", _toml_blocks(), ids=[f"{d}:{n}" for d, n, _ in _toml_blocks()])
def test_toml_blocks_are_accepted_configs(doc: str, line: int, body: str, tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    from agisim_replay.cli import load_config_file
    from agisim_replay.instances import plan_run
    from agisim_replay.pipeline import RunConfig, Simulation, effective_config, make_sinks

    path = tmp_path / "doc.toml"
    path.write_text(body, encoding="utf-8")
    if re.search(r"^\[(matrix|base|run)[].]", body, re.M):  # a campaign plan (docs/campaigns.md)
        from agisim_replay.campaign.plan import check_runs, load_plan

        plan = load_plan(path)
        check_runs(plan)  # every run's gimbal, IMU, outputs and metric options built
        assert plan.runs
        return
    data = load_config_file(str(path))
    src = data.get("source")
    if not src:  # a fragment (a table to add to a config): checked on a synthetic flight
        data["source"] = "synthetic:turn?duration=2"
    elif src in PLACEHOLDERS and PLACEHOLDERS[src][0] == "shared":  # "flight.bin": a real log stands in
        if not (SHARED_LOGS / PLACEHOLDERS[src][1]).is_file():
            pytest.skip(f"needs ../shared/logs/{PLACEHOLDERS[src][1]} (stands for {src})")
        data["source"] = str(SHARED_LOGS / PLACEHOLDERS[src][1])
    elif (ROOT / str(src).split("?")[0]).exists():  # a repo file (samples/...)
        data["source"] = str(ROOT / str(src))
    monkeypatch.chdir(tmp_path)  # relative outputs (sim.mcap) as in a reader's own folder
    cfg = RunConfig(**data)
    sinks = make_sinks(cfg)  # every output (options checked), as run() builds them
    assert sinks or not cfg.outputs
    cfg = effective_config(cfg, sinks)
    # builds the source, the gimbal profile (its options checked), each IMU instance's model
    sim = Simulation(cfg, plan=plan_run(cfg, sinks))
    sim.source.close()


def test_example_configs_are_quoted_verbatim() -> None:
    examples = sorted((ROOT / "docs" / "examples").glob("*.toml"))
    assert examples
    texts = "\n".join(p.read_text(encoding="utf-8") for p in DOCS)
    for ex in examples:
        assert ex.read_text(encoding="utf-8").strip() in texts, f"{ex.name} differs from the doc that shows it"


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("AGISIM_REPLAY_LONG_DOC_CLAIMS"),
                    reason="README's Table 4 is 100 seeds: ~2 min on a quiet machine, 18 min on a loaded 2-core "
                           "one (CI's budget); set AGISIM_REPLAY_LONG_DOC_CLAIMS=1 to reproduce it")
def test_readme_table4_is_what_validate_computes() -> None:
    pytest.importorskip("jsbsim")
    import argparse

    from agisim_replay.commands.validate import add_arguments, evaluate

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| (OFF|ON) \| ours \| (.*) \|$", text, re.M)
    assert len(rows) == 2
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    summary, *_ = evaluate(parser.parse_args(["jsbsim:c310-paper", "--seeds", "100"]))
    keys = ("heading_rad", "pos_n_m", "pos_e_m", "pos_d_m", "vel_n_mps", "vel_e_mps", "vel_d_mps")
    for case, cells in rows:
        res = summary["gimbal_on" if case == "ON" else "gimbal_off"]
        for key, cell in zip(keys, cells.split(" | "), strict=True):
            mean_t, sd_t = (c.strip() for c in cell.split("±"))
            scale = 1e3 if key == "heading_rad" else 1.0  # README prints heading in mrad
            assert res["rmse"][key] * scale == pytest.approx(float(mean_t), abs=_half_unit(mean_t) * 1.0001), (case, key)
            assert res["rmse_sd"][key] * scale == pytest.approx(float(sd_t), abs=_half_unit(sd_t) * 1.0001), (case, key)


@pytest.mark.slow
def test_gimbal_control_c310_stabilize_figures(caplog: pytest.LogCaptureFixture, tmp_path: Path) -> None:
    pytest.importorskip("jsbsim")
    from agisim_replay.cli import load_config_file
    from agisim_replay.pipeline import RunConfig, run

    data = load_config_file(str(ROOT / "docs" / "examples" / "stabilize-c310.toml"))
    data["outputs"] = [str(tmp_path / "c310.npz")]
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        summary = run(RunConfig(**data))
    z = np.load(tmp_path / "c310.npz")
    t, pe = z["t_s"], z["pointing_error_rad"]
    cruise = (t > 60) & (t <= 110)
    doc = (ROOT / "docs" / "gimbal-control.md").read_text(encoding="utf-8")
    rms_doc = re.search(r"residual pointing error RMS \*\*([0-9.]+)e-5 rad\*\* \(max ([0-9.]+)e-4 rad\) over 60–110 s",
                        doc)
    assert rms_doc, "docs/gimbal-control.md no longer states the C310 cruise residual"
    assert np.sqrt(np.mean(pe[cruise] ** 2)) * 1e5 == pytest.approx(float(rms_doc.group(1)), abs=0.05)
    assert pe[cruise].max() * 1e4 == pytest.approx(float(rms_doc.group(2)), abs=0.05)
    turn = (t > 60) & (t <= 120)
    assert np.sqrt(np.mean(pe[turn] ** 2)) == pytest.approx(0.065, abs=0.0005)
    assert pe.max() == pytest.approx(0.31, abs=0.005)
    # the run says where physics bites: tilt at its +30° stop in the strong turn
    warn = [r.getMessage() for r in caplog.records if "travel stop" in r.getMessage()]
    assert len(warn) == 1 and warn[0].startswith("gimbal tilt at its travel stop (-120°/30°) for 6.3 s")
    assert any("gimbal limits met" in m for m in summary["messages"])
    assert np.degrees(z["tilt_rad"].max()) == pytest.approx(30.0, abs=0.01)


@pytest.mark.slow
def test_gimbal_control_wider_tilt_follows_the_turn(tmp_path: Path) -> None:
    pytest.importorskip("jsbsim")
    from agisim_replay.cli import load_config_file
    from agisim_replay.pipeline import RunConfig, run

    data = load_config_file(str(ROOT / "docs" / "examples" / "stabilize-c310.toml"))
    data["outputs"] = [str(tmp_path / "c310.npz")]
    data["gimbal_options"]["angle_max_deg"] = [1e9, 90, 60]
    data["duration_s"] = 120.0
    run(RunConfig(**data))
    z = np.load(tmp_path / "c310.npz")
    turn = z["t_s"] > 60
    pe = z["pointing_error_rad"][turn]
    doc = (ROOT / "docs" / "gimbal-control.md").read_text(encoding="utf-8")
    m = re.search(r"it is followed: RMS \*\*([0-9.]+)e-5 rad\*\*, max ([0-9.]+)e-4 rad over\s+60–120 s", doc)
    assert m, "docs/gimbal-control.md no longer states the wide-travel figures"
    # no stop met: the residual stays near the cruise level through the 55° turn
    assert np.sqrt(np.mean(pe**2)) * 1e5 == pytest.approx(float(m.group(1)), abs=0.05)
    assert pe.max() * 1e4 == pytest.approx(float(m.group(2)), abs=0.05)
    assert np.degrees(z["tilt_rad"].max()) == pytest.approx(47.6, abs=0.1)


def test_jsbsim_doc_airborne_example_flies_level(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    pytest.importorskip("jsbsim")
    from agisim_replay.pipeline import simulate
    from agisim_replay.plugins import make_source

    doc = (ROOT / "docs" / "jsbsim.md").read_text(encoding="utf-8")
    spec = re.search(r'agisim-replay "(jsbsim:c310\?[^"]*)"', doc).group(1)
    with caplog.at_level(logging.WARNING):
        src = make_source(spec, {"imu_rate_hz": 50.0})
        ch = simulate(src, gimbal="off", imu="none", imu_rate_hz=50.0)
    assert "trim" not in src.describe(), src.describe().get("trim")
    assert not [r for r in caplog.records if "trim" in r.getMessage()]
    # straight and level: the height stays within 15 m and the attitude within 1° over the flight
    h = ch.platform.h_m
    assert np.ptp(h) < 15.0, np.ptp(h)
    assert np.degrees(np.ptp(ch.platform.rpy_rad[:, :2], axis=0)).max() < 1.0


def test_jsbsim_trim_that_does_not_hold_is_said(caplog: pytest.LogCaptureFixture) -> None:
    """h=1500 m at 70 m/s: JSBSim reports a converged full trim, but its engine steady state is
    wrong there (the aircraft sinks ~1 m/s at once); auto trim warns, an explicit trim is an error."""
    pytest.importorskip("jsbsim")
    from agisim_replay.errors import SourceError
    from agisim_replay.plugins import make_source

    with caplog.at_level(logging.WARNING):
        src = make_source("jsbsim:c310?h=1500&speed=70&duration=5", {"imu_rate_hz": 50.0})
    assert "does not hold" in src.describe()["trim"]
    assert any("does not hold" in r.getMessage() for r in caplog.records)
    src.close()
    with pytest.raises(SourceError, match="does not hold"):
        make_source("jsbsim:c310?h=1500&speed=70&duration=5&trim=full", {"imu_rate_hz": 50.0})
