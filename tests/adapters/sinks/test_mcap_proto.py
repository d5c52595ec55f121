"""Foxglove profile in protobuf: descriptor sets from schemas/*.proto, vectorised encoding equal
to the protobuf library's serializer, and a file decoded by the protobuf runtime."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("google.protobuf")

from agisim_replay.adapters.sinks import mcap_topics as T  # noqa: E402
from agisim_replay.adapters.sinks.mcap_proto import (  # noqa: E402
    ProtoEncoder,
    ProtoLayout,
    descriptor_set,
    varint_len,
)
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402

FILES = {
    "foxglove.LocationFix": "foxglove/LocationFix.proto",
    "foxglove.FrameTransforms": "foxglove/FrameTransforms.proto",
    "foxglove.PoseInFrame": "foxglove/PoseInFrame.proto",
    "agisim.Imu": "agisim/Imu.proto",
    "agisim.GimbalAngles": "agisim/GimbalAngles.proto",
    "agisim.RobotDescription": "agisim/RobotDescription.proto",
    "agisim.PointingError": "agisim/PointingError.proto",
}


def message_class(name):
    fds = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set(FILES[name]))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def fields(name):
    return {f.name: (f.number, f.type, 3 if f.is_repeated else 1) for f in message_class(name).DESCRIPTOR.fields}


def test_descriptor_sets_define_foxglove_field_numbers():
    """Field names and numbers as in Foxglove's well-known schemas (what the app matches)."""
    D, M, E, S = 1, 11, 14, 9  # FieldDescriptorProto types
    loc = fields("foxglove.LocationFix")
    assert loc["latitude"][:2] == (1, D) and loc["position_covariance"] == (4, D, 3)
    assert loc["position_covariance_type"][:2] == (5, E) and loc["timestamp"][:2] == (6, M)
    assert loc["frame_id"][:2] == (7, S)
    ft = message_class("foxglove.FrameTransforms").DESCRIPTOR.fields_by_name["transforms"]
    assert ft.number == 1 and ft.message_type.full_name == "foxglove.FrameTransform"
    one = {f.name: f.number for f in ft.message_type.fields}
    assert one == {"timestamp": 1, "parent_frame_id": 2, "child_frame_id": 3, "translation": 4, "rotation": 5}
    pif = fields("foxglove.PoseInFrame")
    assert {k: v[0] for k, v in pif.items()} == {"timestamp": 1, "frame_id": 2, "pose": 3}
    assert (
        message_class("agisim.Imu").DESCRIPTOR.fields_by_name["timestamp"].message_type.full_name
        == "google.protobuf.Timestamp"
    )
    # deterministic bytes: the schema record of a file never changes for the same sources
    assert descriptor_set(FILES["agisim.Imu"]) == descriptor_set.__wrapped__(FILES["agisim.Imu"])


def test_varint_lengths():
    v = np.array([0, 127, 128, 16383, 16384, 2**28 - 1, 2**28, 2**35, 2**63 - 1])
    np.testing.assert_array_equal(varint_len(v), [1, 1, 2, 2, 3, 4, 5, 6, 9])


def nonzero(rng, *shape):
    """Values the protobuf serializer will not omit (it drops zero scalars in proto3)."""
    return rng.uniform(0.5, 2.0, shape) * rng.choice([-1.0, 1.0], shape)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40))
def test_encoders_equal_the_protobuf_serializer(seed, n):
    rng = np.random.default_rng(seed)
    # stamps spanning every varint length of seconds and nanos (nanos >= 1: 0 is omitted)
    sec = rng.integers(1, 2**33, n)
    nsec = 10 ** rng.integers(0, 9, n) + rng.integers(0, 9, n)
    stamp = sec * 1_000_000_000 + nsec
    info = type("Info", (), {"extra_fields": {"gnss_valid": 1, "gimbal_cmd_rad": 3, "pointing_error_rad": 1},
                             "geometry": None, "config": {}})()
    topics = {t.schema_name: t for t in T.foxglove_proto_topics(info)}
    assert set(topics) == set(FILES)
    # the encoders behind the topics, driven directly with columns
    imu = ProtoEncoder(
        lambda lay, pat: (
            lay.timestamp(1, "stamp", pat)
            .string(2, "imu_link")
            .quaternion(3, "q")
            .vector3(4, "w")
            .vector3(5, "f")
            .vector3(6, "dth")
            .vector3(7, "dv")
            .double(8, "dt")
        )
    )
    cols = {
        "stamp": stamp,
        "q": nonzero(rng, n, 4),
        "w": nonzero(rng, n, 3),
        "f": nonzero(rng, n, 3),
        "dth": nonzero(rng, n, 3),
        "dv": nonzero(rng, n, 3),
        "dt": nonzero(rng, n),
    }
    flat, lengths = imu.encode(cols)
    cls = message_class("agisim.Imu")
    offs = np.concatenate(([0], np.cumsum(lengths)))
    for k in range(n):
        m = cls()
        m.timestamp.seconds, m.timestamp.nanos = int(sec[k]), int(nsec[k])
        m.frame_id = "imu_link"
        for name, col in (
            ("orientation", "q"),
            ("angular_velocity", "w"),
            ("linear_acceleration", "f"),
            ("delta_angle", "dth"),
            ("delta_velocity", "dv"),
        ):
            sub = getattr(m, name)
            for j, axis in enumerate("xyzw"[: cols[col].shape[1]]):
                setattr(sub, axis, float(cols[col][k, j]))
        m.interval = float(cols["dt"][k])
        assert flat[offs[k] : offs[k + 1]].tobytes() == m.SerializeToString()


def test_location_fix_and_tf_round_trip_with_zeros_and_small_stamps():
    """Zeros are written (valid, the decoder reads them back as 0); stamps near 0 s use
    one-byte varints."""
    n = 4
    stamp = np.array([0, 1, 999_999_999, 128 * 1_000_000_000 + 5])
    fix = ProtoEncoder(
        lambda lay, pat: (
            lay.double(1, "lat")
            .double(2, "lon")
            .double(3, "alt")
            .packed_doubles(4, "cov", 9)
            .varint(5, "cov_type", 1)
            .timestamp(6, "stamp", pat)
            .string(7, "imu_link")
        )
    )
    cov = np.arange(9.0)[None].repeat(n, 0)
    flat, lengths = fix.encode(
        {
            "stamp": stamp,
            "lat": [0.0, 45, -45, 89.9],
            "lon": [0, 1, 2, 3.5],
            "alt": [0.0, -10, 1e4, 1.5],
            "cov": cov,
            "cov_type": np.array([0, 1, 2, 3]),
        }
    )
    cls = message_class("foxglove.LocationFix")
    offs = np.concatenate(([0], np.cumsum(lengths)))
    for k in range(n):
        m = cls.FromString(flat[offs[k] : offs[k + 1]].tobytes())
        assert m.timestamp.seconds * 10**9 + m.timestamp.nanos == stamp[k]
        assert list(m.position_covariance) == list(range(9))
        assert m.position_covariance_type == k and m.frame_id == "imu_link"
    assert len(set(lengths.tolist())) > 1  # several varint patterns, reassembled in order


def test_layout_of_nested_messages_matches_serializer():
    lay = ProtoLayout().timestamp(1, "stamp", (5, 4)).string(2, "map")
    lay.message(3, ProtoLayout().vector3(1, "p").quaternion(2, "q"))
    enc = ProtoEncoder(
        lambda L, pat: (
            L.timestamp(1, "stamp", pat).string(2, "map").message(3, ProtoLayout().vector3(1, "p").quaternion(2, "q"))
        )
    )
    stamp = np.array([1_700_000_000 * 10**9 + 12_345_678])
    p, q = np.array([[1.5, -2.5, 3.25]]), np.array([[0.1, 0.2, 0.3, 0.9]])
    flat, _ = enc.encode({"stamp": stamp, "p": p, "q": q})
    m = message_class("foxglove.PoseInFrame")()
    m.timestamp.seconds, m.timestamp.nanos = 1_700_000_000, 12_345_678
    m.frame_id = "map"
    m.pose.position.x, m.pose.position.y, m.pose.position.z = p[0]
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = q[0]
    assert flat.tobytes() == m.SerializeToString()
    assert len(lay.buf) == len(flat)


def test_protobuf_file_end_to_end(tmp_path):
    """A foxglove/protobuf run: every message decodes with the schema the file carries, values
    equal the simulation, and the topics and counts equal those of the JSON variant."""
    from mcap.reader import make_reader

    from agisim_replay.pipeline import RunConfig, run, simulate

    cfg = dict(imu_rate_hz=100.0, seed=6)
    src = "synthetic:turn?duration=3&epoch_ns=1700000000000000000"
    out = {}
    for enc in ("protobuf", "json"):
        path = tmp_path / f"{enc}.mcap"
        run(
            RunConfig(
                source=src,
                outputs=[str(path)],
                quiet=True,
                sink_options={"mcap": {"profile": "foxglove", "foxglove_encoding": enc}},
                **cfg,
            )
        )
        out[enc] = path
    sim = simulate(src, **cfg)
    decoded: dict[str, list] = {}
    with open(out["protobuf"], "rb") as f:
        reader = make_reader(f)
        classes = {}
        for schema, ch, msg in reader.iter_messages(log_time_order=True):
            assert schema.encoding == "protobuf" and ch.message_encoding == "protobuf"
            if schema.id not in classes:
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                pool = descriptor_pool.DescriptorPool()
                for fd in fds.file:
                    pool.Add(fd)
                classes[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            decoded.setdefault(ch.topic, []).append((msg.log_time, classes[schema.id].FromString(msg.data)))
    with open(out["json"], "rb") as f:
        summary = make_reader(f).get_summary()
    json_counts = {ch.topic: summary.statistics.channel_message_counts[cid] for cid, ch in summary.channels.items()}
    assert {k: len(v) for k, v in decoded.items()} == json_counts
    t_ns = sim.time_ns()
    imu = decoded["/imu/data"]
    assert [lt for lt, _ in imu] == t_ns.tolist()
    for (lt, m), k in zip(imu, range(len(sim)), strict=True):
        assert m.timestamp.seconds * 10**9 + m.timestamp.nanos == lt
        la = m.linear_acceleration
        np.testing.assert_array_equal([la.x, la.y, la.z], sim.meas.f_ibI_bI[k] * [1, -1, -1])
        assert m.interval == sim.dt_s[k]
    idx = {int(t): k for k, t in enumerate(t_ns)}
    for lt, m in decoded["/platform/fix"]:
        assert m.latitude == np.degrees(sim.platform.lat_rad[idx[lt]]) and m.position_covariance_type == 0
    (_, urdf), = decoded["/robot_description"]
    assert urdf.data.startswith("<?xml")
    for lt, m in decoded["/tf"]:
        assert [t.child_frame_id for t in m.transforms] == list(T.TF_FRAMES[1:])
        R = np.eye(3)
        for tr in m.transforms:
            x, y, z, w = tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w
            R = R @ np.array(
                [
                    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
                ]
            )
        ned2enu = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
        # map axes vs local ENU: < 200 m from the anchor -> < 4e-5 rad
        np.testing.assert_allclose(R, ned2enu @ sim.imu.C_b_n[idx[lt]] @ np.diag([1, -1, -1.0]), atol=1e-4)
    assert out["protobuf"].stat().st_size < out["json"].stat().st_size
