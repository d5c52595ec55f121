"""MCAP sink end to end: pipeline.run / the CLI into .mcap, decoded with the real readers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

mcap_reader = pytest.importorskip("mcap.reader")
mcap_ros2_decoder = pytest.importorskip("mcap_ros2.decoder")

from agisim_replay.cli import main  # noqa: E402
from agisim_replay.pipeline import RunConfig, run, simulate  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
FLIP = np.diag([1.0, -1.0, -1.0])  # FRD <-> FLU
NED2ENU = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)


def decoded(path):
    out = {}
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[mcap_ros2_decoder.DecoderFactory()])
        for _s, ch, msg, dec in reader.iter_decoded_messages(log_time_order=True):
            out.setdefault(ch.topic, []).append((msg.log_time, dec))
    return out


def q2dcm(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def ecef(lat, lon, h):
    rn = A / np.sqrt(1 - E2 * np.sin(lat) ** 2)
    return np.array(
        [
            (rn + h) * np.cos(lat) * np.cos(lon),
            (rn + h) * np.cos(lat) * np.sin(lon),
            (rn * (1 - E2) + h) * np.sin(lat),
        ]
    )


def C_e_n(lat, lon):
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    return np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])


def test_static_level_imu_reads_plus_g_in_ros_and_minus_g_in_frd(tmp_path):
    cfg = dict(imu_rate_hz=100.0, gimbal="off", seed=5)
    src = "synthetic:static?duration=2"
    path = tmp_path / "static.mcap"
    run(RunConfig(source=src, outputs=[str(path)], quiet=True, **cfg))
    frd = simulate(src, **cfg)
    topics = decoded(path)
    fz_ros = np.array([m.linear_acceleration.z for _, m in topics["/imu/data"]])
    fz_true = np.array([m.linear_acceleration.z for _, m in topics["/imu/truth"]])
    # same run, same seed: the ROS value is exactly the FRD value with z flipped
    np.testing.assert_array_equal(fz_ros, -frd.meas.f_ibI_bI[:, 2])
    # gravity at 32 deg, 1500 m is 9.790 m/s^2 (Somigliana minus free-air 4.6e-3)
    assert np.all((fz_true > 9.785) & (fz_true < 9.795))
    assert np.all(frd.true.f_ibI_bI[:, 2] < -9.785)
    assert abs(fz_ros.mean() - fz_true.mean()) < 0.05


def test_orientation_and_tf_equal_imu_truth_end_to_end(tmp_path):
    cfg = dict(imu_rate_hz=100.0, seed=2)  # default sine gimbal: all three axes move
    src = "synthetic:turn?duration=4"
    path = tmp_path / "turn.mcap"
    run(RunConfig(source=src, outputs=[str(path)], quiet=True, **cfg))
    sim = simulate(src, **cfg)
    topics = decoded(path)
    idx = {int(t): k for k, t in enumerate(sim.time_ns())}
    assert len(topics["/imu/data"]) == len(sim)
    for lt, m in topics["/imu/data"]:
        k = idx[lt]
        # float64 quaternion round trip: 1e-12
        np.testing.assert_allclose(q2dcm(m.orientation), NED2ENU @ sim.imu.C_b_n[k] @ FLIP, atol=1e-12)
    p = sim.platform
    r0 = ecef(p.lat_rad[0], p.lon_rad[0], p.h_m[0])
    C0 = NED2ENU @ C_e_n(p.lat_rad[0], p.lon_rad[0])
    assert len(topics["/tf"]) >= 4 * 50
    for lt, m in topics["/tf"]:
        k = idx[lt]
        R, t = np.eye(3), np.zeros(3)
        for tf in m.transforms:
            t = t + R @ np.array([tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z])
            R = R @ q2dcm(tf.transform.rotation)
        lat, lon, h = sim.imu.lat_rad[k], sim.imu.lon_rad[k], sim.imu.h_m[k]
        # the rigid chain vs the IMU truth attitude: equal up to lever arm / earth radius
        # (0.14 m / 6.4e6 m ~ 2e-8 rad) if the IMU's NED is taken at its own position
        np.testing.assert_allclose(R, C0 @ C_e_n(lat, lon).T @ sim.imu.C_b_n[k] @ FLIP, atol=1e-7)
        # composed translation = IMU truth position in map; ECEF magnitudes 6e6 m -> 1e-6 m
        np.testing.assert_allclose(t, C0 @ (ecef(lat, lon, h) - r0), atol=1e-6)


def test_same_input_and_seed_give_identical_bytes(tmp_path, monkeypatch):
    """Same input, config and seed -> the same bytes, wherever the file is written (absolute or
    relative target, any directory): the metadata holds the output's file name only."""

    def once(target, seed=9):
        run(RunConfig(source="synthetic:turn?duration=3", outputs=[str(target)], imu_rate_hz=200.0, seed=seed,
                      quiet=True))
        return Path(target).read_bytes()

    (tmp_path / "a").mkdir()
    (tmp_path / "b" / "deeper").mkdir(parents=True)
    first = once(tmp_path / "a" / "run.mcap")
    assert once(tmp_path / "b" / "deeper" / "run.mcap") == first
    monkeypatch.chdir(tmp_path / "b")
    assert once("run.mcap") == first
    assert str(tmp_path).encode() not in first
    assert once(tmp_path / "a" / "seed10.mcap", seed=10) != first


def test_cli_foxglove_profile(tmp_path):
    path = tmp_path / "fox.mcap"
    assert (
        main(
            [
                "synthetic:turn?duration=2",
                "--out",
                str(path),
                "--mcap-profile",
                "foxglove",
                "--imu-rate",
                "100",
                "-q",
            ]
        )
        == 0
    )
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        summary = reader.get_summary()
        by_topic = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        msgs = list(reader.iter_messages(topics=["/platform/fix"]))
        assert reader.get_header().profile == ""
    assert by_topic["/platform/fix"] == "foxglove.LocationFix" and "/gnss/fix" not in by_topic
    assert by_topic["/tf"] == "foxglove.FrameTransforms"
    fix = json.loads(msgs[0][2].data)
    assert 31.9 < fix["latitude"] < 32.1 and fix["position_covariance_type"] == 0


@pytest.mark.parametrize("where", ["missing", "proc"])
def test_cli_bad_output_directory(tmp_path, capsys, where):
    target = tmp_path / "nope" / "x.mcap" if where == "missing" else Path("/proc/agisim-x.mcap")
    if where == "proc" and not Path("/proc/self").is_dir():
        pytest.skip("needs Linux /proc")
    rc = main(["synthetic:static?duration=1", "--out", str(target), "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 1
    assert err.startswith("agisim-replay: error:") and "\n" not in err
    assert not target.exists() and not Path(str(target) + ".partial").exists()


def test_tlog_sample_keeps_its_epoch_and_sha256(tmp_path):
    """The c310 sample log: stamps on the log's real clock, source file's SHA-256 recorded."""
    import hashlib

    pytest.importorskip("pymavlink")
    sample = REPO / "samples" / "c310_paper.tlog"
    if not sample.exists():
        pytest.skip("samples/c310_paper.tlog not present")
    path = tmp_path / "c310.mcap"
    run(RunConfig(source=str(sample), outputs=[str(path)], duration_s=5.0, quiet=True))
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        stats = reader.get_summary().statistics
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["agisim-replay"]
    assert meta["source_sha256"] == hashlib.sha256(sample.read_bytes()).hexdigest()
    assert int(meta["t0_ns"]) > 10**18  # a 2020s epoch in ns
    assert stats.message_start_time > int(meta["t0_ns"])
    assert (stats.message_end_time - stats.message_start_time) / 1e9 == pytest.approx(5.0, abs=0.02)


def test_cli_sink_options_and_toml_config(tmp_path, capsys):
    """--sink-opt mcap.KEY=VALUE and a [sink_options.mcap] table reach the sink; a bad key is
    a one-line usage error (exit 2)."""
    path = tmp_path / "opts.mcap"
    conf = tmp_path / "run.toml"
    conf.write_text('[sink_options.mcap]\ncompression = "lz4"\ntf_rate_hz = 0\n')
    argv = [
        "synthetic:turn?duration=2",
        "--out",
        str(path),
        "--imu-rate",
        "100",
        "-q",
        "--config",
        str(conf),
        "--sink-opt",
        "mcap.fix_rate_hz=2",
    ]
    assert main(argv) == 0
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        summary = reader.get_summary()
    topics = {ch.topic: cid for cid, ch in summary.channels.items()}
    assert "/tf" not in topics
    assert {c.compression for c in summary.chunk_indexes} == {"lz4"}
    assert summary.statistics.channel_message_counts[topics["/platform/fix"]] <= 5
    capsys.readouterr()
    rc = main(["synthetic:turn?duration=2", "--out", str(tmp_path / "x.mcap"), "-q", "--sink-opt", "mcap.bogus=1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("agisim-replay: error: unknown mcap option") and "\n" not in err
    assert not (tmp_path / "x.mcap").exists()


def test_pointing_profile_publishes_commanded_angles(tmp_path) -> None:
    """A point/stabilize run carries its commanded angles as /gimbal/command joint states."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from agisim_replay.pipeline import RunConfig, run

    out = tmp_path / "stab.mcap"
    run(RunConfig(source="synthetic:turn?duration=6", outputs=[str(out)], gimbal="stabilize",
                  imu="none", quiet=True))
    got: dict[str, list[list[float]]] = {"/gimbal/command": [], "/gimbal/joint_states": []}
    with open(out, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, ch, _, dec in reader.iter_decoded_messages(topics=list(got)):
            got[ch.topic].append(list(dec.position))
    cmd, act = np.array(got["/gimbal/command"]), np.array(got["/gimbal/joint_states"])
    assert cmd.shape == act.shape and len(cmd) > 100
    # the stabiliser commands the angles that hold the sensor; its servos follow with a lag, so
    # commanded and actual differ, but by far less than the platform's own motion
    assert 0 < np.max(np.abs(cmd - act)) < 0.05


@pytest.mark.parametrize("profile", ["ros2", "foxglove"])
def test_command_and_pointing_error_topics_in_both_profiles(tmp_path, profile) -> None:
    """/gimbal/command and /gimbal/pointing_error carry the profile's commanded angles and
    pointing error (ImuChunk.extra) at the joint-state rate, in both profiles; a profile without
    them (sine) has neither topic."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    cfg = dict(source="synthetic:turn?duration=3", imu_rate_hz=100.0, gimbal="point:32.004,52.002,1400", seed=2)
    sim = simulate(cfg["source"], **{k: v for k, v in cfg.items() if k != "source"})
    path = tmp_path / "p.mcap"
    run(RunConfig(outputs=[str(path)], quiet=True, sink_options={"mcap": {"profile": profile}}, **cfg))
    got: dict[str, list] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, ch, msg in reader.iter_messages(topics=["/gimbal/command", "/gimbal/pointing_error"]):
            got.setdefault(ch.topic, []).append(msg)
        decode = DecoderFactory()
        summary = reader.get_summary()
    idx = {int(t): k for k, t in enumerate(sim.time_ns())}
    rows = [idx[m.log_time] for m in got["/gimbal/pointing_error"]]
    assert len(rows) == 151 and rows == [idx[m.log_time] for m in got["/gimbal/command"]]
    if profile == "ros2":
        schemas = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
        dec = {t: decode.decoder_for("cdr", schemas[t]) for t in got}
        err = [dec["/gimbal/pointing_error"](m.data).angle for m in got["/gimbal/pointing_error"]]
        cmd = [dec["/gimbal/command"](m.data).position for m in got["/gimbal/command"]]
    else:
        err = [json.loads(m.data)["angle"] for m in got["/gimbal/pointing_error"]]
        cmd = [[(d := json.loads(m.data))["pan"], d["tilt"], d["roll"]] for m in got["/gimbal/command"]]
    np.testing.assert_array_equal(err, sim.extra["pointing_error_rad"][rows])
    np.testing.assert_array_equal(cmd, sim.extra["gimbal_cmd_rad"][rows])
    # the pointing profile solves the angles exactly: its error is rounding, not degrees
    assert max(err) < 1e-6

    sine = tmp_path / "s.mcap"
    run(RunConfig(source=cfg["source"], outputs=[str(sine)], imu_rate_hz=100.0, quiet=True,
                  sink_options={"mcap": {"profile": profile}}))
    with open(sine, "rb") as fh:
        topics = {ch.topic for ch in make_reader(fh).get_summary().channels.values()}
    assert not topics & {"/gimbal/command", "/gimbal/pointing_error"}
