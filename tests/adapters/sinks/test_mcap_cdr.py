"""The vectorised CDR encoders equal mcap_ros2's reference serializer byte for byte."""

from __future__ import annotations

import numpy as np
import pytest
from agisim_replay.adapters.sinks import mcap_topics as T
from agisim_replay.adapters.sinks.mcap_cdr import CdrLayout
from agisim_replay.adapters.sinks.mcap_schemas import SEPARATOR, ros2msg_text
from hypothesis import given, settings
from hypothesis import strategies as st

_dynamic = pytest.importorskip("mcap_ros2._dynamic")


def reference(schema: str):
    return _dynamic.serialize_dynamic(schema, ros2msg_text(schema))[schema]


def stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}


def vec(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def quat(q) -> dict:
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


rng = np.random.default_rng(7)
N = 5
T_NS = np.array([0, 1, 999_999_999, 1_700_000_000_123_456_789, 2_000_000_000_000_000_001])


def test_imu_layout_matches_reference():
    enc = T._imu_layout()
    cols = {
        "stamp": T_NS,
        "q": rng.standard_normal((N, 4)),
        "q_cov": rng.standard_normal((N, 9)),
        "w": rng.standard_normal((N, 3)),
        "w_cov": rng.standard_normal((N, 9)),
        "f": rng.standard_normal((N, 3)),
        "f_cov": rng.standard_normal((N, 9)),
    }
    out = enc.encode(N, cols)
    ref = reference("sensor_msgs/msg/Imu")
    for k in range(N):
        msg = {
            "header": {"stamp": stamp(int(T_NS[k])), "frame_id": "imu_link"},
            "orientation": quat(cols["q"][k]),
            "orientation_covariance": cols["q_cov"][k].tolist(),
            "angular_velocity": vec(cols["w"][k]),
            "angular_velocity_covariance": cols["w_cov"][k].tolist(),
            "linear_acceleration": vec(cols["f"][k]),
            "linear_acceleration_covariance": cols["f_cov"][k].tolist(),
        }
        assert out[k].tobytes() == ref(msg)


def test_increments_layout_matches_reference():
    enc = T._increments_layout()
    cols = {
        "stamp": T_NS,
        "dt": rng.random(N),
        "dv": rng.standard_normal((N, 3)),
        "dth": rng.standard_normal((N, 3)),
    }
    out = enc.encode(N, cols)
    ref = reference("agisim_msgs/msg/ImuIncrements")
    for k in range(N):
        msg = {
            "header": {"stamp": stamp(int(T_NS[k])), "frame_id": "imu_link"},
            "interval": float(cols["dt"][k]),
            "delta_velocity": vec(cols["dv"][k]),
            "delta_angle": vec(cols["dth"][k]),
        }
        assert out[k].tobytes() == ref(msg)


def test_navsatfix_layout_matches_reference():
    enc = T._navsat_layout()
    cols = {
        "stamp": T_NS,
        "lat": rng.uniform(-90, 90, N),
        "lon": rng.uniform(-180, 180, N),
        "alt": rng.uniform(-100, 1e4, N),
        "cov": rng.random((N, 9)),
        "cov_type": 3,
    }
    out = enc.encode(N, cols)
    ref = reference("sensor_msgs/msg/NavSatFix")
    for k in range(N):
        msg = {
            "header": {"stamp": stamp(int(T_NS[k])), "frame_id": "imu_link"},
            "status": {"status": 0, "service": 1},
            "latitude": float(cols["lat"][k]),
            "longitude": float(cols["lon"][k]),
            "altitude": float(cols["alt"][k]),
            "position_covariance": cols["cov"][k].tolist(),
            "position_covariance_type": 3,
        }
        assert out[k].tobytes() == ref(msg)


@pytest.mark.parametrize("child", ["base_link", "imu_link"])
def test_odometry_layout_matches_reference(child):
    enc = T._odom_layout(child)
    cols = {
        "stamp": T_NS,
        "p": rng.standard_normal((N, 3)),
        "q": rng.standard_normal((N, 4)),
        "v": rng.standard_normal((N, 3)),
        "w": rng.standard_normal((N, 3)),
    }
    out = enc.encode(N, cols)
    ref = reference("nav_msgs/msg/Odometry")
    for k in range(N):
        msg = {
            "header": {"stamp": stamp(int(T_NS[k])), "frame_id": "odom"},
            "child_frame_id": child,
            "pose": {
                "pose": {"position": vec(cols["p"][k]), "orientation": quat(cols["q"][k])},
                "covariance": [0.0] * 36,
            },
            "twist": {
                "twist": {"linear": vec(cols["v"][k]), "angular": vec(cols["w"][k])},
                "covariance": [0.0] * 36,
            },
        }
        assert out[k].tobytes() == ref(msg)


def test_tf_layout_matches_reference():
    enc = T._tf_layout()
    cols = {"stamp": T_NS}
    for i in range(len(T.TF_FRAMES) - 1):
        cols[f"t{i}"] = rng.standard_normal((N, 3))
        cols[f"q{i}"] = rng.standard_normal((N, 4))
    out = enc.encode(N, cols)
    ref = reference("tf2_msgs/msg/TFMessage")
    for k in range(N):
        msg = {
            "transforms": [
                {
                    "header": {"stamp": stamp(int(T_NS[k])), "frame_id": T.TF_FRAMES[i]},
                    "child_frame_id": T.TF_FRAMES[i + 1],
                    "transform": {
                        "translation": vec(cols[f"t{i}"][k]),
                        "rotation": quat(cols[f"q{i}"][k]),
                    },
                }
                for i in range(len(T.TF_FRAMES) - 1)
            ]
        }
        assert out[k].tobytes() == ref(msg)


def test_joint_state_layout_matches_reference():
    enc = T._joint_layout()
    cols = {"stamp": T_NS, "pos": rng.standard_normal((N, 3))}
    out = enc.encode(N, cols)
    ref = reference("sensor_msgs/msg/JointState")
    for k in range(N):
        msg = {
            "header": {"stamp": stamp(int(T_NS[k])), "frame_id": ""},
            "name": list(T.JOINT_NAMES),
            "position": cols["pos"][k].tolist(),
            "velocity": [],
            "effort": [],
        }
        assert out[k].tobytes() == ref(msg)


@settings(max_examples=60, deadline=None)
@given(
    frame=st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=0x2FF), max_size=12),
    t_ns=st.integers(min_value=0, max_value=2**31 * 10**9 - 1),
    x=st.floats(allow_nan=False, width=64),
    y=st.floats(allow_nan=False, width=64),
    i=st.integers(min_value=-(2**31), max_value=2**31 - 1),
)
def test_layout_builder_alignment_matches_reference(frame, t_ns, x, y, i):
    """Any frame-id length (which shifts every later field's alignment) encodes like the
    reference; exercised with a small ad-hoc message mixing 1/2/4/8-byte fields."""
    enc = (
        CdrLayout()
        .header("stamp", frame)
        .field("b", "u1")
        .field("x", "f8")
        .field("i", "i4")
        .field("s", "u2")
        .field("y", "f8")
        .build()
    )
    out = enc.encode(1, {"stamp": [t_ns], "b": 7, "x": x, "i": i, "s": 65535, "y": y})
    text = (
        "std_msgs/Header header\nuint8 b\nfloat64 x\nint32 i\nuint16 s\nfloat64 y\n"
        + f"{SEPARATOR}\nMSG: std_msgs/Header\n"
        + ros2msg_text("std_msgs/msg/Header")
    )
    ref = _dynamic.serialize_dynamic("test_msgs/msg/Mixed", text)["test_msgs/msg/Mixed"]
    msg = {
        "header": {"stamp": stamp(t_ns), "frame_id": frame},
        "b": 7,
        "x": x,
        "i": i,
        "s": 65535,
        "y": y,
    }
    assert out[0].tobytes() == ref(msg)
