"""The gimbal URDF on /robot_description: an independent URDF kinematics library (pytransform3d)
given the /gimbal/joint_states angles puts every link where the /tf chain of the same sample
puts it, for the default and a non-trivial geometry."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mcap_ros2.decoder")
urdf_mod = pytest.importorskip("pytransform3d.urdf")

from agisim_replay.adapters.sinks.urdf import gimbal_urdf  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402

from agisim_replay.pipeline import RunConfig, run  # noqa: E402
from agisim_replay.records import GimbalGeometry  # noqa: E402

LINKS = ("gimbal_pan", "gimbal_tilt", "gimbal_roll", "imu_link")


def _T(tf) -> np.ndarray:
    t, q = tf.transform.translation, tf.transform.rotation
    x, y, z, w = q.x, q.y, q.z, q.w
    out = np.eye(4)
    out[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    out[:3, 3] = [t.x, t.y, t.z]
    return out


GEOMETRIES = {
    "default": {},
    "offset": {"l_bcgP_bc": [0.3, -0.1, 0.2], "l_gPgT_gP": [0.02, 0.01, 0.15], "l_gTgR_gT": [0.12, -0.03, 0.01],
               "l_gRbI_gR": [0.01, 0.02, -0.03],
               "C_bI_gR": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
               @ np.array([[np.cos(0.3), 0.0, np.sin(0.3)], [0.0, 1.0, 0.0], [-np.sin(0.3), 0.0, np.cos(0.3)]])},
}


@pytest.mark.parametrize("name", sorted(GEOMETRIES))
def test_urdf_kinematics_equal_the_tf_chain(tmp_path, name):
    geometry = {k: np.asarray(v).tolist() for k, v in GEOMETRIES[name].items()}
    path = tmp_path / "g.mcap"
    run(RunConfig(source="synthetic:turn?duration=2", outputs=[str(path)], imu_rate_hz=50.0, geometry=geometry,
                  quiet=True, sink_options={"mcap": {"tf_rate_hz": 10, "joint_state_rate_hz": 10}}))
    got: dict[str, dict[int, object]] = {"/tf": {}, "/gimbal/joint_states": {}, "/robot_description": {}}
    with open(path, "rb") as fh:
        for _, ch, msg, dec in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=list(got)):
            got[ch.topic][msg.log_time] = dec
    (urdf,) = got["/robot_description"].values()
    assert urdf.data == gimbal_urdf(GimbalGeometry(**{k: np.asarray(v) for k, v in geometry.items()}))
    tm = urdf_mod.UrdfTransformManager()
    tm.load_urdf(urdf.data)
    assert set(got["/tf"]) == set(got["/gimbal/joint_states"]) and len(got["/tf"]) == 21  # 2 s at 10 Hz from 0.02 s: slots 0..20
    moved = 0.0
    for t, tf in got["/tf"].items():
        js = got["/gimbal/joint_states"][t]
        for joint, angle in zip(js.name, js.position, strict=True):
            tm.set_joint(joint, angle)
        chain = {x.child_frame_id: x for x in tf.transforms}
        T = np.eye(4)
        for link in LINKS:
            T = T @ _T(chain[link])
            # pytransform3d: pose of the link in base_link
            np.testing.assert_allclose(tm.get_transform(link, "base_link"), T, atol=1e-12, err_msg=link)
        moved = max(moved, float(np.abs(js.position).max()))
    assert moved > 0.3  # the sine profile moved every joint by up to pi/6 (so axes and signs are checked)
