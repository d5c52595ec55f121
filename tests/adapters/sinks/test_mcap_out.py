"""McapSink: round trips through the real mcap reader and mcap_ros2 decoder, frames, robustness."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from agisim_replay.errors import SinkError, UsageError
from agisim_replay.records import (
    GimbalGeometry,
    ImuChunk,
    ImuSignals,
    PoseTruth,
    RunInfo,
)

mcap_reader = pytest.importorskip("mcap.reader")
mcap_ros2_decoder = pytest.importorskip("mcap_ros2.decoder")

from agisim_replay.adapters.sinks.mcap_out import McapSink  # noqa: E402

# ----------------------------------------------------------------------------- fixture physics
A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)
W_IE = 7.292115e-5


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _somigliana(lat):
    s2 = np.sin(lat) ** 2
    return 9.7803253359 * (1 + 0.00193185265241 * s2) / np.sqrt(1 - E2 * s2)


def _pose(lat, lon, h, v_n, C):
    from scipy.spatial.transform import Rotation

    rpy = Rotation.from_matrix(C).as_euler("ZYX")[:, ::-1]
    return PoseTruth(lat, lon, h, v_n, C, rpy)


def make_run(kind="turn", duration_s=2.0, rate_hz=200.0, t0_ns=1_700_000_000_123_456_789, seed=1):
    """One ImuChunk of a hand-made, geometrically consistent run (IMU truth = platform +
    gimbal chain with the default geometry); signals are simple functions, with noise added."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * rate_hz))
    t = np.arange(1, n + 1) / rate_hz
    dt = np.full(n, 1 / rate_hz)
    lat0, lon0, h0 = np.radians(45.0), np.radians(7.0), 300.0
    geo = GimbalGeometry()
    if kind == "static":
        lat, lon, h = np.full(n, lat0), np.full(n, lon0), np.full(n, h0)
        C_bc_n = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        v_n = np.zeros((n, 3))
        gim = np.zeros((n, 3))
    else:
        R = 200.0
        yaw = 0.3 * t
        rm = A * (1 - E2) / (1 - E2 * np.sin(lat0) ** 2) ** 1.5
        rn = A / np.sqrt(1 - E2 * np.sin(lat0) ** 2)
        north, east = R * np.sin(yaw), R * (1 - np.cos(yaw))
        lat = lat0 + north / (rm + h0)
        lon = lon0 + east / ((rn + h0) * np.cos(lat0))
        h = h0 + 5 * np.sin(0.5 * t)
        v_n = np.stack([60 * np.cos(yaw), 60 * np.sin(yaw), -2.5 * np.cos(0.5 * t)], -1)
        C_bc_n = _rz(yaw) @ _ry(0.05 * np.sin(t)) @ _rx(0.3 + 0.0 * t)
        gim = np.stack(
            [
                (np.pi / 6) * np.sin(2 * np.pi * t / 4),
                (np.pi / 6) * np.sin(2 * np.pi * t / 6),
                (np.pi / 12) * np.sin(2 * np.pi * t / 10),
            ],
            -1,
        )
    C_bI_bc = _rz(gim[:, 0]) @ _ry(gim[:, 1]) @ _rx(gim[:, 2]) @ geo.C_bI_gR
    C_bI_n = C_bc_n @ C_bI_bc

    # IMU position: platform + lever arms, resolved in NED, converted to small lat/lon offsets
    def mv(C, v):
        return np.einsum("nij,nj->ni", C, np.broadcast_to(v, (n, 3)))

    l_bc = geo.l_bcgP_bc + mv(
        _rz(gim[:, 0]),
        geo.l_gPgT_gP + mv(_ry(gim[:, 1]), geo.l_gTgR_gT + mv(_rx(gim[:, 2]), geo.l_gRbI_gR)),
    )
    l_n = np.einsum("nij,nj->ni", C_bc_n, l_bc)
    rm = A * (1 - E2) / (1 - E2 * np.sin(lat) ** 2) ** 1.5
    rn = A / np.sqrt(1 - E2 * np.sin(lat) ** 2)
    ilat = lat + l_n[:, 0] / (rm + h)
    ilon = lon + l_n[:, 1] / ((rn + h) * np.cos(lat))
    ih = h - l_n[:, 2]
    g = _somigliana(lat)
    f_n = np.stack([np.zeros(n), np.zeros(n), -g], -1)
    f_true = np.einsum("nji,nj->ni", C_bI_n, f_n)
    w_n = np.stack([W_IE * np.cos(lat), np.zeros(n), -W_IE * np.sin(lat)], -1)
    w_true = np.einsum("nji,nj->ni", C_bI_n, w_n)
    if kind != "static":
        w_true = w_true + np.stack([0.1 * np.sin(t), 0.2 * np.cos(t), 0.3 * np.ones(n)], -1)
        f_true = f_true + np.stack([np.sin(3 * t), np.cos(2 * t), 0.1 * t], -1)
    f_sd, w_sd = np.array([0.02, 0.03, 0.04]), np.array([1e-3, 2e-3, 3e-3])
    f_meas = f_true + rng.standard_normal((n, 3)) * f_sd
    w_meas = w_true + rng.standard_normal((n, 3)) * w_sd
    true = ImuSignals(f_true, w_true, f_true * dt[:, None], w_true * dt[:, None])
    meas = ImuSignals(f_meas, w_meas, f_meas * dt[:, None], w_meas * dt[:, None])
    v_I = v_n + 0.0  # lever-arm velocity ignored (not checked)
    chunk = ImuChunk(
        t0_ns=t0_ns,
        t_s=t,
        dt_s=dt,
        meas=meas,
        true=true,
        imu=_pose(ilat, ilon, ih, v_I, C_bI_n),
        platform=_pose(lat, lon, h, v_n, C_bc_n),
        gimbal_rad=gim,
    )
    info = RunInfo(
        t0_ns=t0_ns,
        imu_rate_hz=rate_hz,
        geometry=geo,
        config={
            "source": f"synthetic:{kind}",
            "imu_rate_hz": rate_hz,
            "seed": seed,
            "sink_options": {"mcap": {}},
            "geometry": {"l_gPgT_gP": [0, 0, 0.1]},
        },
        seed=seed,
        source={"name": f"synthetic:{kind}", "sha256": "ab" * 32},
        noise_f_sd=f_sd,
        noise_omega_sd=w_sd,
        version="0.1.0",
    )
    return chunk, info


def split(chunk, chunk_s, rate_hz):
    k = int(round(chunk_s * rate_hz))
    return [chunk.take(slice(i, i + k)) for i in range(0, len(chunk), k)]


def write_file(path, chunk, info, options=None, chunk_s=0.5, status="ok"):
    sink = McapSink(str(path), dict(options or {}))
    sink.open(info)
    for c in split(chunk, chunk_s, info.imu_rate_hz):
        sink.write(c)
    return sink.close(status)


# ----------------------------------------------------------------------------- reading helpers
def read_all(path):
    """{topic: [(log_time, decoded)]}, the summary and the metadata, via the real reader."""
    out = {}
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[mcap_ros2_decoder.DecoderFactory()])
        summary = reader.get_summary()
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return out, summary, meta


def read_raw(path):
    out = {}
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((schema, channel, message))
    return out


def q2dcm(q):
    """quaternion x, y, z, w -> DCM (child axes -> parent axes), written out independently."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


FLIP = np.diag([1.0, -1.0, -1.0])  # FRD <-> FLU
NED2ENU = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])


def ecef(lat, lon, h):
    rn = A / np.sqrt(1 - E2 * np.sin(lat) ** 2)
    return np.stack(
        [
            (rn + h) * np.cos(lat) * np.cos(lon),
            (rn + h) * np.cos(lat) * np.sin(lon),
            (rn * (1 - E2) + h) * np.sin(lat),
        ],
        -1,
    )


def C_e_n(lat, lon):
    """ECEF -> NED at (lat, lon)."""
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    return np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])


def vec(v):
    return np.array([v.x, v.y, v.z])


def quat(q):
    return np.array([q.x, q.y, q.z, q.w])


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


# Tolerances: values are float64 written and read back bit-exactly except where a frame change
# is applied (a few float64 operations: ~1e-15 relative) or a quaternion is formed and turned
# back into a DCM (~1e-15). 1e-12 leaves room for accumulated rounding, 1e-9 m for positions of
# a few hundred metres from ECEF differences (~6e6 m magnitudes * 1e-16).
EPS = 1e-12
EPS_POS_M = 1e-8


@pytest.fixture(scope="module")
def turn_file(tmp_path_factory):
    chunk, info = make_run("turn", duration_s=2.0, rate_hz=200.0)
    path = tmp_path_factory.mktemp("mcap") / "turn.mcap"
    msg = write_file(path, chunk, info, chunk_s=0.37)
    return path, chunk, info, msg


def test_round_trip_every_ros_topic(turn_file):
    path, chunk, info, msg = turn_file
    assert msg.startswith("wrote ")
    topics, summary, _ = read_all(path)
    t_ns = chunk.time_ns()
    n = len(chunk)
    assert set(topics) == {
        "/imu/data",
        "/imu/increments",
        "/imu/truth",
        "/platform/fix",
        "/platform/odom",
        "/imu/odom",
        "/tf",
        "/gimbal/joint_states",
        "/robot_description",
    }
    # every IMU sample, in order, stamped with the stream clock
    for name in ("/imu/data", "/imu/increments"):
        got = topics[name]
        assert [lt for lt, _ in got] == t_ns.tolist()
        assert [stamp_ns(m.header) for _, m in got] == t_ns.tolist()
        assert all(m.header.frame_id == "imu_link" for _, m in got)
    imu = np.array([np.r_[vec(m.angular_velocity), vec(m.linear_acceleration)] for _, m in topics["/imu/data"]])
    np.testing.assert_array_equal(imu[:, :3], chunk.meas.omega_ibI_bI * [1, -1, -1])
    np.testing.assert_array_equal(imu[:, 3:], chunk.meas.f_ibI_bI * [1, -1, -1])
    cov = topics["/imu/data"][0][1]
    np.testing.assert_allclose(
        np.reshape(cov.angular_velocity_covariance, (3, 3)),
        np.diag(info.noise_omega_sd**2),
        rtol=EPS,
    )
    np.testing.assert_allclose(
        np.reshape(cov.linear_acceleration_covariance, (3, 3)),
        np.diag(info.noise_f_sd**2),
        rtol=EPS,
    )
    inc = np.array([np.r_[m.interval, vec(m.delta_velocity), vec(m.delta_angle)] for _, m in topics["/imu/increments"]])
    np.testing.assert_array_equal(inc[:, 0], chunk.dt_s)
    np.testing.assert_array_equal(inc[:, 1:4], chunk.meas.dv_ibI_bI * [1, -1, -1])
    np.testing.assert_array_equal(inc[:, 4:], chunk.meas.dtheta_ibI_bI * [1, -1, -1])
    # decimated truth topics: the first sample of every 1/rate slot of the stream clock
    for name, rate in (
        ("/imu/truth", 50),
        ("/platform/fix", 10),
        ("/platform/odom", 50),
        ("/imu/odom", 50),
        ("/tf", 50),
        ("/gimbal/joint_states", 50),
    ):
        times = np.array([lt for lt, _ in topics[name]])
        slots = t_ns // int(1e9 / rate)
        expect = t_ns[np.r_[True, slots[1:] != slots[:-1]]]
        np.testing.assert_array_equal(times, expect, err_msg=name)
    idx = {int(t): k for k, t in enumerate(t_ns)}
    for lt, m in topics["/imu/truth"]:
        k = idx[lt]
        np.testing.assert_array_equal(vec(m.linear_acceleration), chunk.true.f_ibI_bI[k] * [1, -1, -1])
        np.testing.assert_array_equal(vec(m.angular_velocity), chunk.true.omega_ibI_bI[k] * [1, -1, -1])
        assert not np.any(m.linear_acceleration_covariance)
    for lt, m in topics["/platform/fix"]:
        k = idx[lt]
        np.testing.assert_allclose(
            [m.latitude, m.longitude, m.altitude],
            [np.degrees(chunk.platform.lat_rad[k]), np.degrees(chunk.platform.lon_rad[k]), chunk.platform.h_m[k]],
            rtol=EPS,
        )
        # truth claims no accuracy: covariance unknown (type 0, zeros), frame of the platform
        assert m.status.status == 0 and m.position_covariance_type == 0 and not any(m.position_covariance)
        assert m.header.frame_id == "base_link" and stamp_ns(m.header) == lt
    for lt, m in topics["/gimbal/joint_states"]:
        assert m.name == ["gimbal_pan_joint", "gimbal_tilt_joint", "gimbal_roll_joint"]
        np.testing.assert_array_equal(m.position, chunk.gimbal_rad[idx[lt]])
    # odometry: map = ENU at the first platform position
    p = chunk.platform
    r0 = ecef(p.lat_rad[0], p.lon_rad[0], p.h_m[0])
    C0 = NED2ENU @ C_e_n(p.lat_rad[0], p.lon_rad[0])
    for name, pose in (("/platform/odom", chunk.platform), ("/imu/odom", chunk.imu)):
        for lt, m in topics[name]:
            k = idx[lt]
            assert m.header.frame_id == "odom"  # REP-105; odom = map (tf map -> odom is the identity)
            assert m.child_frame_id == ("base_link" if name == "/platform/odom" else "imu_link")
            pos = C0 @ (ecef(pose.lat_rad[k], pose.lon_rad[k], pose.h_m[k]) - r0)
            np.testing.assert_allclose(vec(m.pose.pose.position), pos, atol=EPS_POS_M)
            C_flu_map = C0 @ C_e_n(pose.lat_rad[k], pose.lon_rad[k]).T @ pose.C_b_n[k] @ FLIP
            np.testing.assert_allclose(q2dcm(quat(m.pose.pose.orientation)), C_flu_map, atol=EPS)
            v_body = FLIP @ pose.C_b_n[k].T @ pose.v_n[k]
            np.testing.assert_allclose(vec(m.twist.twist.linear), v_body, atol=EPS * 100)
    # summary: statistics agree with what was read
    stats = summary.statistics
    assert stats.message_count == sum(len(v) for v in topics.values())
    assert stats.message_start_time == t_ns[0] and stats.message_end_time == t_ns[-1]
    assert summary.chunk_indexes and len(summary.schemas) == 7
    (_, urdf), = topics["/robot_description"]
    assert urdf.data.startswith('<?xml version="1.0"?>') and '<robot name="agisim_gimbal">' in urdf.data
    # MCAP ros2 profile: every channel carries offered_qos_profiles (YAML; none recorded)
    assert all(ch.metadata == {"offered_qos_profiles": "[]"} for ch in summary.channels.values())
    assert n == len(topics["/imu/data"])


def test_static_level_imu_reads_plus_g_on_z(tmp_path):
    """REP-103: a level IMU at rest reads about +9.8 m/s^2 up in FLU; the FRD input reads -g."""
    chunk, info = make_run("static", duration_s=1.0, rate_hz=100.0)
    path = tmp_path / "static.mcap"
    write_file(path, chunk, info)
    topics, _, _ = read_all(path)
    fz = np.array([m.linear_acceleration.z for _, m in topics["/imu/data"]])
    g = _somigliana(np.radians(45.0))
    assert np.all(chunk.meas.f_ibI_bI[:, 2] < -9.7)
    # mean of 100 samples with sd 0.04: 6 sigma of the mean is 0.024 m/s^2
    assert abs(fz.mean() - g) < 6 * 0.04 / np.sqrt(len(fz))
    assert 9.79 < fz.mean() < 9.82
    # level, facing north: FLU body x = north, y = west, z = up -> yaw 90 deg in ENU
    q = quat(topics["/imu/data"][0][1].orientation)
    np.testing.assert_allclose(q2dcm(q), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=EPS)


def test_orientation_and_tf_chain_equal_imu_truth(turn_file):
    """/imu/data orientation is the IMU truth attitude (FLU in local ENU); composing the /tf
    chain map->...->imu_link gives the IMU truth attitude and position in map."""
    path, chunk, info, _ = turn_file
    topics, _, _ = read_all(path)
    t_ns = chunk.time_ns()
    idx = {int(t): k for k, t in enumerate(t_ns)}
    for lt, m in topics["/imu/data"]:
        k = idx[lt]
        expect = NED2ENU @ chunk.imu.C_b_n[k] @ FLIP
        np.testing.assert_allclose(q2dcm(quat(m.orientation)), expect, atol=EPS)
    p = chunk.platform
    r0 = ecef(p.lat_rad[0], p.lon_rad[0], p.h_m[0])
    C0 = NED2ENU @ C_e_n(p.lat_rad[0], p.lon_rad[0])
    for lt, m in topics["/tf"]:
        k = idx[lt]
        chain = [(tf.header.frame_id, tf.child_frame_id) for tf in m.transforms]
        assert chain == [  # REP-105: map -> odom -> base_link, then the gimbal
            ("map", "odom"),
            ("odom", "base_link"),
            ("base_link", "gimbal_pan"),
            ("gimbal_pan", "gimbal_tilt"),
            ("gimbal_tilt", "gimbal_roll"),
            ("gimbal_roll", "imu_link"),
        ]
        assert all(stamp_ns(tf.header) == lt for tf in m.transforms)
        odom = m.transforms[0].transform
        assert list(vec(odom.translation)) == [0, 0, 0] and list(quat(odom.rotation)) == [0, 0, 0, 1]
        R, t = np.eye(3), np.zeros(3)
        for tf in m.transforms:
            t = t + R @ vec(tf.transform.translation)
            R = R @ q2dcm(quat(tf.transform.rotation))
        lat, lon = chunk.imu.lat_rad[k], chunk.imu.lon_rad[k]
        # C_bI_n is resolved in the local NED at the IMU; the rigid chain uses the platform's
        # local NED: they differ by lever arm / earth radius (0.14 m / 6.4e6 m ~ 2e-8 rad)
        np.testing.assert_allclose(R, C0 @ C_e_n(lat, lon).T @ chunk.imu.C_b_n[k] @ FLIP, atol=1e-7)
        # the fixture places the IMU by a first-order lat/lon offset: ~1e-9 m for 0.14 m arms
        np.testing.assert_allclose(t, C0 @ (ecef(lat, lon, chunk.imu.h_m[k]) - r0), atol=1e-6)
        # near the anchor the local ENU of the IMU and the map axes agree to ~distance/R_earth
        np.testing.assert_allclose(R, NED2ENU @ chunk.imu.C_b_n[k] @ FLIP, atol=1e-4)


def test_imu_odom_angular_rate_is_truth_minus_earth_rate(turn_file):
    path, chunk, _, _ = turn_file
    topics, _, _ = read_all(path)
    idx = {int(t): k for k, t in enumerate(chunk.time_ns())}
    for lt, m in topics["/imu/odom"]:
        k = idx[lt]
        lat = chunk.imu.lat_rad[k]
        w_ie_n = W_IE * np.array([np.cos(lat), 0, -np.sin(lat)])
        w = FLIP @ (chunk.true.omega_ibI_bI[k] - chunk.imu.C_b_n[k].T @ w_ie_n)
        np.testing.assert_allclose(vec(m.twist.twist.angular), w, atol=EPS)


def test_platform_odom_angular_rate_is_backward_difference(turn_file):
    """base_link rate = rotvec(C_{k-1}^T C_k)/dt in FLU; for this fixture (yaw rate 0.3 rad/s,
    slow pitch, constant roll) it must be close to the analytic body rate."""
    from scipy.spatial.transform import Rotation

    path, chunk, _, _ = turn_file
    topics, _, _ = read_all(path)
    idx = {int(t): k for k, t in enumerate(chunk.time_ns())}
    C = chunk.platform.C_b_n
    for lt, m in topics["/platform/odom"][1:]:
        k = idx[lt]
        # rate w.r.t. the local NED frames; the map-frame difference adds transport rate
        # (v/R ~ 1e-5 rad/s) -> compare at 1e-4 rad/s
        w = Rotation.from_matrix(C[k - 1].T @ C[k]).as_rotvec() / chunk.dt_s[k]
        np.testing.assert_allclose(vec(m.twist.twist.angular), FLIP @ w, atol=1e-4)


@pytest.mark.parametrize("piece_s", [0.13, 0.011])
def test_chunking_does_not_change_messages(tmp_path, piece_s):
    """Messages are independent of how the stream is cut, bit for bit (chunk_s=0: the sink
    encodes every piece as it comes, so pieces of 2 samples are encoded on their own)."""
    chunk, info = make_run("turn", duration_s=1.0, rate_hz=200.0)
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_file(a, chunk, info, {"chunk_s": 0}, chunk_s=1.0)
    write_file(b, chunk, info, {"chunk_s": 0}, chunk_s=piece_s)
    ra, rb = read_raw(a), read_raw(b)
    assert ra.keys() == rb.keys()
    for topic in ra:
        assert [(m.log_time, m.sequence, m.data) for _, _, m in ra[topic]] == [
            (m.log_time, m.sequence, m.data) for _, _, m in rb[topic]
        ]


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("profile", ["ros2", "foxglove", "foxglove+protobuf"])
def test_same_input_gives_identical_bytes(tmp_path, compression, profile):
    chunk, info = make_run("turn", duration_s=1.0, rate_hz=200.0)
    opts = {"compression": compression, "profile": profile.split("+")[0], "chunk_bytes": 20000}
    if "+" in profile:
        opts["foxglove_encoding"] = profile.split("+")[1]
    write_file(tmp_path / "a.mcap", chunk, info, opts)
    write_file(tmp_path / "b.mcap", chunk, info, opts)
    data = (tmp_path / "a.mcap").read_bytes()
    assert data == (tmp_path / "b.mcap").read_bytes()
    with open(tmp_path / "a.mcap", "rb") as f:
        reader = mcap_reader.make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.library == "agisim-replay/0.1.0"
        assert header.profile == ("ros2" if profile == "ros2" else "")
        assert len(summary.chunk_indexes) > 1
        assert {c.compression for c in summary.chunk_indexes} == {"" if compression == "none" else compression}
        assert sum(1 for _ in reader.iter_messages()) == summary.statistics.message_count


def test_stream_reader_sees_the_same_messages(turn_file):
    """A reader without the index (streaming, e.g. a pipe) decodes every record, CRCs checked."""
    path, _, _, _ = turn_file
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        n = sum(isinstance(r, Message) for r in StreamReader(f, validate_crcs=True).records)
    indexed = sum(len(v) for v in read_raw(path).values())
    assert n == indexed


def test_metadata_record_holds_provenance(turn_file):
    path, _, info, _ = turn_file
    _, _, meta = read_all(path)
    m = meta["agisim-replay"]
    assert m["version"] == info.version and m["seed"] == str(info.seed)
    assert json.loads(m["config"]) == json.loads(json.dumps(info.config))
    assert m["source_name"] == info.source["name"] and m["source_sha256"] == info.source["sha256"]
    assert meta["agisim-replay.run"]["status"] == "ok"


def test_foxglove_profile_json(tmp_path):
    chunk, info = make_run("turn", duration_s=1.0, rate_hz=200.0)
    path = tmp_path / "fox.mcap"
    write_file(path, chunk, info, {"profile": "foxglove"})
    raw = read_raw(path)
    t_ns = chunk.time_ns()
    idx = {int(t): k for k, t in enumerate(t_ns)}
    names = {topic: (v[0][0].name, v[0][0].encoding, v[0][1].message_encoding) for topic, v in raw.items()}
    assert names["/platform/fix"] == ("foxglove.LocationFix", "jsonschema", "json")
    assert names["/robot_description"] == ("agisim.RobotDescription", "jsonschema", "json")
    assert names["/tf"] == ("foxglove.FrameTransforms", "jsonschema", "json")
    assert names["/platform/pose"] == ("foxglove.PoseInFrame", "jsonschema", "json")
    assert names["/imu/data"] == ("agisim.Imu", "jsonschema", "json")
    for _topic, msgs in raw.items():
        schema = json.loads(msgs[0][0].data)
        assert schema["title"] == msgs[0][0].name
        for _, _, m in msgs:
            doc = json.loads(m.data)
            props = set(schema["properties"])
            assert set(doc) <= props and props - set(doc) == set()
    imu = [json.loads(m.data) for _, _, m in raw["/imu/data"]]
    assert len(imu) == len(chunk)
    for d, k in zip(imu, range(len(chunk)), strict=True):
        assert d["timestamp"]["sec"] * 10**9 + d["timestamp"]["nsec"] == t_ns[k]
        la = d["linear_acceleration"]
        np.testing.assert_array_equal([la["x"], la["y"], la["z"]], chunk.meas.f_ibI_bI[k] * [1, -1, -1])
        assert d["interval"] == chunk.dt_s[k]
    for _, _, m in raw["/platform/fix"]:
        d = json.loads(m.data)
        k = idx[m.log_time]
        assert d["latitude"] == np.degrees(chunk.platform.lat_rad[k])
        assert d["altitude"] == chunk.platform.h_m[k]
        assert d["position_covariance_type"] == 0 and d["frame_id"] == "base_link"
    for _, _, m in raw["/tf"]:
        d = json.loads(m.data)
        assert [(t["parent_frame_id"], t["child_frame_id"]) for t in d["transforms"]][-1] == (
            "gimbal_roll",
            "imu_link",
        )
        R = np.eye(3)
        for tr in d["transforms"]:
            r = tr["rotation"]
            R = R @ q2dcm([r["x"], r["y"], r["z"], r["w"]])
        k = idx[m.log_time]
        np.testing.assert_allclose(R, NED2ENU @ chunk.imu.C_b_n[k] @ FLIP, atol=1e-4)


# ----------------------------------------------------------------------------- robustness
def test_interrupted_close_finishes_a_valid_file(tmp_path):
    chunk, info = make_run("turn", duration_s=1.0, rate_hz=200.0)
    path = tmp_path / "int.mcap"
    sink = McapSink(str(path), {"chunk_bytes": 20000})
    sink.open(info)
    parts = split(chunk, 0.25, 200.0)
    sink.write(parts[0])
    sink.write(parts[1])
    # a Ctrl-C in the middle of a file write: half a record hits the disk
    sink._file.write(b"\x06" + b"\xff" * 100)
    msg = sink.close("interrupted")
    assert "interrupted" in msg and str(path) in msg
    assert not Path(str(path) + ".partial").exists()
    topics, summary, meta = read_all(path)
    assert len(topics["/imu/data"]) == 100
    assert summary.statistics.message_count == sum(len(v) for v in topics.values())
    assert meta["agisim-replay.run"]["status"] == "interrupted"


def test_failed_close_leaves_nothing(tmp_path):
    chunk, info = make_run("turn", duration_s=0.5, rate_hz=200.0)
    path = tmp_path / "fail.mcap"
    sink = McapSink(str(path), {})
    sink.open(info)
    sink.write(chunk)
    assert Path(str(path) + ".partial").exists() and not path.exists()
    assert sink.close("failed") is None
    assert list(tmp_path.iterdir()) == []


def test_refuses_to_overwrite_without_option(tmp_path):
    chunk, info = make_run("static", duration_s=0.1, rate_hz=100.0)
    path = tmp_path / "x.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(SinkError, match="already exists"):
        McapSink(str(path), {}).open(info)
    assert path.read_bytes() == b"precious"
    write_file(path, chunk, info, {"overwrite": True})
    assert path.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_missing_directory_is_one_line_error(tmp_path):
    _, info = make_run("static", duration_s=0.1, rate_hz=100.0)
    target = tmp_path / "nope" / "x.mcap"
    with pytest.raises(SinkError) as err:
        McapSink(str(target), {}).open(info)
    assert "does not exist" in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "nope").exists()


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root ignores permissions")
def test_unwritable_directory_is_one_line_error(tmp_path):
    _, info = make_run("static", duration_s=0.1, rate_hz=100.0)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(SinkError) as err:
            McapSink(str(ro / "x.mcap"), {}).open(info)
        assert "\n" not in str(err.value) and "x.mcap" in str(err.value)
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o700)


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux /proc")
def test_unwritable_location_is_one_line_error_even_for_root():
    """/proc refuses new files for every user, root included."""
    _, info = make_run("static", duration_s=0.1, rate_hz=100.0)
    with pytest.raises(SinkError) as err:
        McapSink("/proc/agisim-test.mcap", {}).open(info)
    assert "\n" not in str(err.value) and str(err.value).startswith("cannot write /proc/")
    assert not os.path.exists("/proc/agisim-test.mcap.partial")


@pytest.mark.parametrize(
    "options, match",
    [
        ({"bogus": 1}, "unknown mcap option"),
        ({"profile": "ros1"}, "profile"),
        ({"compression": "gzip"}, "compression"),
        ({"fix_rate_hz": -1}, "fix_rate_hz"),
        ({"tf_rate_hz": "fast"}, "tf_rate_hz"),
        ({"overwrite": "maybe"}, "overwrite"),
        ({"foxglove_encoding": "xml", "profile": "foxglove"}, "foxglove_encoding"),
        ({"foxglove_encoding": "protobuf"}, "profile=foxglove only"),
    ],
)
def test_bad_options_are_usage_errors(tmp_path, options, match):
    with pytest.raises(UsageError, match=match):
        McapSink(str(tmp_path / "x.mcap"), options)


def test_query_parameters_select_profile_and_rates(tmp_path):
    chunk, info = make_run("turn", duration_s=1.0, rate_hz=200.0)
    path = tmp_path / "q.mcap"
    sink = McapSink(f"{path}?profile=foxglove&fix_rate_hz=2&tf_rate_hz=0", {})
    sink.open(info)
    sink.write(chunk)
    sink.close("ok")
    raw = read_raw(path)
    assert "/tf" not in raw
    slots = chunk.time_ns() // 500_000_000  # 2 Hz: first sample of each 0.5 s slot
    assert len(raw["/platform/fix"]) == len(np.unique(slots))
    assert raw["/imu/data"][0][1].message_encoding == "json"
    with pytest.raises(UsageError):
        McapSink(f"{path}?nope=1", {})


def test_no_rate_differencing_across_a_segment_gap(tmp_path):
    """A new segment (after a gap) must not difference its first attitude against the last one
    before the gap: its first platform rate is the forward difference inside the segment."""
    from dataclasses import replace

    chunk, info = make_run("turn", duration_s=1.0, rate_hz=200.0)
    first, second = chunk.take(slice(0, 100)), chunk.take(slice(100, 200))
    # the second segment starts 10 s later with the attitude rotated by 90 deg of yaw
    Rz = _rz(np.full(100, np.pi / 2))
    second = replace(
        second,
        t_s=second.t_s + 10.0,
        segment=1,
        platform=replace(second.platform, C_b_n=Rz @ second.platform.C_b_n),
    )
    path = tmp_path / "gap.mcap"
    sink = McapSink(str(path), {"odom_rate_hz": 200})
    sink.open(info)
    sink.write(first)
    sink.write(second)
    sink.close("ok")
    odom = read_all(path)[0]["/platform/odom"]
    w = np.array([vec(m.twist.twist.angular) for _, m in odom])
    # analytic body rate of the fixture is below 0.35 rad/s; a difference across the jump
    # would show ~ (pi/2) / 5 ms = 314 rad/s
    assert np.abs(w).max() < 1.0
    np.testing.assert_allclose(w[100], w[101], atol=1e-3)


def test_negative_log_time_is_a_sink_error(tmp_path):
    chunk, info = make_run("static", duration_s=0.1, rate_hz=100.0, t0_ns=0)
    from dataclasses import replace

    sink = McapSink(str(tmp_path / "neg.mcap"), {})
    sink.open(info)
    with pytest.raises(SinkError, match=">= 0"):
        sink.write(replace(chunk, t_s=chunk.t_s - 1.0))
    sink.close("failed")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("profile", ["ros2", "foxglove"])
def test_virtual_gnss_fixes_on_gnss_fix(tmp_path, profile):
    """When the run carries virtual GNSS (validation.gnss_extra columns), /gnss/fix holds those
    fixes, stamped at their time of validity, with the diagonal covariance of the receiver's
    error model (ENU); without it there is no /gnss/fix at all."""
    from dataclasses import replace

    from agisim_replay.pipeline import GNSS_FIELDS
    from agisim_replay.validation.gnss import GnssConfig, gnss_extra

    chunk, info = make_run("turn", duration_s=2.0, rate_hz=200.0)
    info = replace(info, extra_fields=dict(GNSS_FIELDS))
    cfg = GnssConfig(rate_hz=2.0, latency_s=0.05)
    chunk = replace(chunk, extra=gnss_extra(chunk, cfg, seed=3))
    ex = chunk.extra
    rows = np.nonzero(ex["gnss_valid"])[0]
    assert len(rows) >= 3
    path = tmp_path / "vg.mcap"
    write_file(path, chunk, info, {"profile": profile}, chunk_s=2.0)
    t_ns = chunk.time_ns()
    if profile == "ros2":
        fixes = read_all(path)[0]["/gnss/fix"]
        assert [lt for lt, _ in fixes] == t_ns[rows].tolist()
        for (_, m), k in zip(fixes, rows, strict=True):
            assert stamp_ns(m.header) == chunk.t0_ns + round(ex["gnss_t_valid_s"][k] * 1e9)
            assert m.latitude == np.degrees(ex["gnss_lat_rad"][k])
            assert m.altitude == ex["gnss_h_m"][k] and m.position_covariance_type == 2
            var_n = ex["gnss_pos_var_n"][k]
            np.testing.assert_array_equal(np.reshape(m.position_covariance, (3, 3)), np.diag(var_n[[1, 0, 2]]))
            assert m.header.frame_id == "imu_link" and min(var_n) > 0.1
    else:
        fixes = read_raw(path)["/gnss/fix"]
        assert [m.log_time for _, _, m in fixes] == t_ns[rows].tolist()
        for (_, _, m), k in zip(fixes, rows, strict=True):
            d = json.loads(m.data)
            assert d["longitude"] == np.degrees(ex["gnss_lon_rad"][k])
            assert d["position_covariance_type"] == 2
            assert d["position_covariance"] == np.diag(ex["gnss_pos_var_n"][k][[1, 0, 2]]).ravel().tolist()
