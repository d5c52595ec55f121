"""Several IMUs from one truth (DESIGN §1): instances, mounts, seed streams, rates, routing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from agisim_replay.cli import main
from agisim_replay.errors import UsageError
from agisim_replay.instances import plan_run
from agisim_replay.pipeline import RunConfig, Simulation, run, simulate
from agisim_replay.records import concat_chunks

SOURCE = "synthetic:turn?duration=3"
ZERO_ARMS = {"l_gPgT_gP": [0, 0, 0], "l_gTgR_gT": [0, 0, 0]}


def instance_chunks(config: RunConfig) -> dict:
    sim = Simulation(config)
    out: dict = {}
    for group in sim.chunk_sets():
        for c in group:
            out.setdefault(c.name, []).append(c)
    sim.source.close()
    return {k: concat_chunks(v) for k, v in out.items()}


def assert_same(a, b) -> None:  # noqa: ANN001 - two ImuChunks, compared bit for bit
    np.testing.assert_array_equal(a.t_s, b.t_s)
    for rec in ("meas", "true", "imu", "platform"):
        ra, rb = getattr(a, rec), getattr(b, rec)
        for f in ra.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(ra, f), getattr(rb, f), err_msg=f"{rec}.{f}")


@pytest.mark.parametrize("kinematics", ["exact", "paper"])
def test_body_imu_equals_a_gimbal_off_run_bit_for_bit(kinematics: str) -> None:
    # a body IMU at a lever arm with a mounting rotation, beside the sine gimbal's IMU; the same
    # IMU computed by a run whose gimbal is off and whose chain puts b_I at that lever arm
    lever, C = [0.3, -0.1, 0.2], [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    multi = instance_chunks(RunConfig(
        source=SOURCE, kinematics=kinematics, seed=4, chunk_s=0.7, imus=[
            {"name": "payload", "mount": "gimbal"},
            {"name": "autopilot", "mount": "body", "preset": "consumer-mems", "l_bcbI_bc": lever, "C_bI_bc": C}]))
    off = simulate(SOURCE, kinematics=kinematics, seed=4, gimbal="off", imu="consumer-mems",
                   geometry={**ZERO_ARMS, "l_bcgP_bc": lever, "C_bI_gR": C},
                   imus=[{"name": "x", "stream": 1}])
    assert_same(multi["autopilot"], off)
    np.testing.assert_array_equal(multi["autopilot"].gimbal_rad, 0.0)  # no joints between b_c and it
    # and the gimbal IMU of the same run is the single-IMU run of that gimbal, bit for bit
    assert_same(multi["payload"], simulate(SOURCE, kinematics=kinematics, seed=4))
    # the lever arm and the mounting are there: the two IMUs measure different things
    assert not np.allclose(multi["autopilot"].true.f_ibI_bI, multi["payload"].true.f_ibI_bI, atol=0.1)


def test_a_body_imu_at_the_origin_measures_the_platform_motion() -> None:
    # physics: at the b_c origin with identity mounting, b_I is b_c: its truth is the platform's,
    # to the rounding of the chain's ECEF -> geodetic conversion (the platform keeps the source's
    # exact geodetic pose): ~1 ulp, i.e. 1e-15 rad (6 nm), 1e-8 m of height at 6.4e6 m from the centre
    ch = instance_chunks(RunConfig(source=SOURCE, imus=[{"name": "ap", "mount": "body", "preset": "none"}]))["ap"]
    for f, atol in (("lat_rad", 1e-15), ("lon_rad", 1e-15), ("h_m", 1e-8), ("v_n", 1e-12), ("C_b_n", 1e-14)):
        np.testing.assert_allclose(getattr(ch.imu, f), getattr(ch.platform, f), rtol=0, atol=atol, err_msg=f)


def test_instances_draw_independent_noise() -> None:
    ch = instance_chunks(RunConfig(source="synthetic:static?duration=20", imu="consumer-mems", imus=[
        {"name": "a", "mount": "body"}, {"name": "b", "mount": "body"}]))
    na = ch["a"].meas.omega_ibI_bI - ch["a"].true.omega_ibI_bI
    nb = ch["b"].meas.omega_ibI_bI - ch["b"].true.omega_ibI_bI
    assert not np.array_equal(na, nb)
    # 4000 samples: independent white noise correlates within ~3/sqrt(N) = 0.05
    for i in range(3):
        a, b = na[:, i] - na[:, i].mean(), nb[:, i] - nb[:, i].mean()
        assert abs(np.corrcoef(a, b)[0, 1]) < 0.05


def test_a_slower_imu_integrates_the_grid_and_is_chunk_invariant() -> None:
    cfg = dict(source=SOURCE, imu_rate_hz=400.0, imus=[
        {"name": "fast", "mount": "body", "preset": "none", "rate_hz": 400},
        {"name": "slow", "mount": "gimbal", "preset": "none", "rate_hz": 100}])
    a = instance_chunks(RunConfig(chunk_s=0.37, **cfg))
    b = instance_chunks(RunConfig(chunk_s=20.0, **cfg))
    assert_same(a["slow"], b["slow"])  # chunking changes no bit
    slow = a["slow"]
    ref = simulate(SOURCE, imu="none", imu_rate_hz=100.0)
    np.testing.assert_array_equal(slow.t_s, ref.t_s)
    np.testing.assert_array_equal(slow.imu.C_b_n, ref.imu.C_b_n)
    # four 2.5 ms Lobatto integrals summed vs one 10 ms integral of the same smooth motion:
    # both are exact to the quadrature's ~1e-17 relative error; rounding of the sums ~1e-15
    np.testing.assert_allclose(slow.true.dv_ibI_bI, ref.true.dv_ibI_bI, rtol=0, atol=1e-13)
    np.testing.assert_allclose(slow.true.dtheta_ibI_bI, ref.true.dtheta_ibI_bI, rtol=0, atol=1e-13)
    assert np.all(slow.dt_s == 0.01) and len(slow) == len(ref)


def test_outputs_carry_what_the_plan_says(tmp_path: Path) -> None:
    csv, mcap = tmp_path / "p.csv", tmp_path / "all.mcap"
    cfg = RunConfig(source=SOURCE, outputs=[str(csv), str(mcap)], quiet=True, imu_rate_hz=400, imus=[
        {"name": "autopilot", "mount": "body", "preset": "consumer-mems"},
        {"name": "payload", "mount": "gimbal", "rate_hz": 200, "outputs": [str(csv)]}])
    run(cfg)
    assert len(np.loadtxt(csv, delimiter=",", skiprows=1)) == 600  # 3 s of the 200 Hz payload
    with open(mcap, "rb") as fh:
        s = make_reader(fh).get_summary()
    topics = {c.topic: s.statistics.channel_message_counts[k] for k, c in s.channels.items()}
    # an MCAP named by no instance holds every one, each under its own namespace
    assert topics["/imu/autopilot/data"] == 1200 and topics["/imu/payload/data"] == 600
    assert "/imu/data" not in topics and topics["/tf"] == 151
    meta = next(m for m in make_reader(open(mcap, "rb")).iter_metadata() if m.name == "agisim-replay")
    assert '"name":"autopilot"' in meta.metadata["imus"] and '"mount":"body"' in meta.metadata["imus"]


def test_one_imu_keeps_todays_topics(tmp_path: Path) -> None:
    path = tmp_path / "one.mcap"
    run(RunConfig(source=SOURCE, outputs=[str(path)], quiet=True))
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        topics = sorted(c.topic for c in reader.get_summary().channels.values())
        meta = next(m for m in reader.iter_metadata() if m.name == "agisim-replay")
    assert topics == ["/gimbal/joint_states", "/imu/data", "/imu/increments", "/imu/odom", "/imu/truth",
                      "/platform/fix", "/platform/odom", "/robot_description", "/tf"]
    assert "imus" not in meta.metadata
    # the configuration record keeps its old keys (the new ones appear only when used)
    for key in ("imus", "autopilot_imu", "lead_in_s"):
        assert f'"{key}"' not in meta.metadata["config"]


class _Out:
    def __init__(self, target: str, mount: str = "gimbal", multi: bool = False) -> None:
        self.target, self.imu_mount, self.multi_imu = target, mount, multi


def test_default_instances_follow_the_outputs() -> None:
    one = plan_run(RunConfig(source=SOURCE), [_Out("a.csv")])
    assert [i.name for i in one.instances] == ["imu"] and one.carried == {"a.csv": ["imu"]}
    sitl = plan_run(RunConfig(source=SOURCE, imu="tactical"), [_Out("sitl", "body"), _Out("a.csv"), _Out("m", multi=True)])
    assert [(i.name, i.mount, i.stream, i.preset) for i in sitl.instances] == [
        ("payload", "gimbal", 0, "tactical"), ("autopilot", "body", 1, "tactical")]
    assert sitl.carried == {"sitl": ["autopilot"], "a.csv": ["payload"], "m": ["payload", "autopilot"]}
    own = plan_run(RunConfig(source=SOURCE, autopilot_imu="body:consumer-mems"), [_Out("sitl", "body")])
    assert own.instance("autopilot").preset == "consumer-mems" and [i.name for i in own.active] == ["autopilot"]
    legacy = plan_run(RunConfig(source=SOURCE, autopilot_imu="gimbal"), [_Out("sitl", "body")])
    assert legacy.carried == {"sitl": ["imu"]}


@pytest.mark.parametrize("imus, outs, match", [
    ([{"name": "a"}, {"name": "a"}], [], "unique"),
    ([{"name": "1a"}], [], "name"),
    ([{"name": "a", "mount": "wing"}], [], "mount"),
    ([{"name": "a", "rate_hz": 150}, {"name": "b", "rate_hz": 400}], [], "divide"),
    ([{"name": "a", "l_bcbI_bc": [1, 0, 0]}], [], "body"),
    ([{"name": "a", "mount": "body", "C_bI_bc": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}], [], "rotation"),
    ([{"name": "a", "colour": "red"}], [], "unknown key"),
    ([{"name": "a", "outputs": ["x.csv"]}, {"name": "b", "outputs": ["x.csv"]}], [_Out("x.csv")], "holds one IMU"),
    ([{"name": "a", "outputs": ["y.csv"]}], [_Out("x.csv")], "not an output"),
])
def test_bad_instances_are_usage_errors(imus: list, outs: list, match: str) -> None:
    with pytest.raises(UsageError, match=match):
        plan_run(RunConfig(source=SOURCE, imus=imus), outs)


def test_imu_tables_in_a_config_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv_a, csv_p = tmp_path / "autopilot.csv", tmp_path / "payload.csv"
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'''source = "{SOURCE}"
imu_rate_hz = 400
[[imu]]
name = "autopilot"
mount = "body"
preset = "consumer-mems"
outputs = ["{csv_a}"]
[[imu]]
name = "payload"
mount = "gimbal"
preset = "tactical"
rate_hz = 200
outputs = ["{csv_p}"]
''')
    assert main(["--config", str(cfg), "--quiet"]) == 0
    a = np.loadtxt(csv_a, delimiter=",", skiprows=1)
    p = np.loadtxt(csv_p, delimiter=",", skiprows=1)
    assert len(a) == 1200 and len(p) == 600
    np.testing.assert_allclose(np.diff(p[:, 0]), 0.005, atol=1e-12)
