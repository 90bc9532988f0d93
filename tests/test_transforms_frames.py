"""Frame graph and the sim <-> world mapping."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from s2r.core.errors import ConfigError
from transforms.frame_graph import FrameGraph
from transforms.rigid import invert, make_T, rotation_about_z
from transforms.sim_mapping import SimMapping, wrap_angle


def _T(yaw, t):
    return make_T(rotation_about_z(yaw), t)


def test_frame_graph_chains_and_inverts():
    g = FrameGraph()
    A, B, C = _T(0.1, [1, 0, 0]), _T(-0.7, [0, 2, 0]), _T(2.0, [0, 0, 3])
    g.add("world", "cam0", A)
    g.add("world", "base", B)
    g.add("base", "tool0", C)
    assert np.allclose(g.get("cam0", "tool0"), invert(A) @ B @ C, atol=1e-12)
    assert np.allclose(g.get("tool0", "cam0"), invert(g.get("cam0", "tool0")), atol=1e-12)
    assert np.allclose(g.get("world", "world"), np.eye(4))
    assert g.path("cam0", "tool0") == ["cam0", "world", "base", "tool0"]


def test_frame_graph_errors_name_the_frame():
    g = FrameGraph()
    g.add("world", "cam0", np.eye(4))
    g.add("base", "tool0", np.eye(4))
    with pytest.raises(ConfigError, match="unknown frame 'cam9'"):
        g.get("world", "cam9")
    with pytest.raises(ConfigError, match="'tool0' is not connected to frame 'world'"):
        g.get("world", "tool0")
    with pytest.raises(ConfigError, match="T_world_cam1"):
        g.add("world", "cam1", np.diag([1, 1, -1, 1.0]))


def test_default_mapping_matches_spec():
    m = SimMapping()
    assert np.allclose(m.sim_to_world_xy([256, 256]), [0, 0])
    assert np.allclose(m.sim_to_world_xy([356, 206]), [0.1, -0.05])
    assert np.allclose(m.sim_to_world_pose2d([300, 200, math.pi / 4]), [0.044, -0.056, math.pi / 4])
    assert np.allclose(m.sim_to_world_point([256, 266])[..., 2], m.push_height)


mappings = st.builds(
    SimMapping,
    scale=st.floats(1e-4, 1e-2),
    rotation=st.floats(-math.pi, math.pi),
    sim_origin=st.tuples(st.floats(0, 512), st.floats(0, 512)),
    offset_xy=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
)


@given(mappings, st.floats(0, 512), st.floats(0, 512), st.floats(-10, 10))
def test_mapping_round_trips(m, u, v, th):
    pose = np.array([u, v, th])
    back = m.world_to_sim_pose2d(m.sim_to_world_pose2d(pose))
    assert np.allclose(back[:2], pose[:2], atol=1e-8)
    assert abs(wrap_angle(back[2] - th)) < 1e-9
    assert np.allclose(m.world_to_sim_xy(m.sim_to_world_xy([u, v])), [u, v], atol=1e-8)


@given(mappings)
def test_mapping_preserves_handedness_and_scale(m):
    # +u then +v maps to a counter-clockwise pair in world (no mirror), distances scale
    o, a, b = m.sim_to_world_xy([[0, 0], [10, 0], [0, 10]])
    cross = (a - o)[0] * (b - o)[1] - (a - o)[1] * (b - o)[0]
    assert cross > 0
    assert math.isclose(np.linalg.norm(a - o), 10 * m.scale, rel_tol=1e-9)


def test_mapping_refuses_reflection_and_bad_values():
    with pytest.raises(ConfigError, match="reflection"):
        SimMapping.from_dict({"linear": [[0.001, 0], [0, -0.001]]})
    with pytest.raises(ConfigError, match="positive"):
        SimMapping.from_dict({"scale": -0.001})
    with pytest.raises(ConfigError, match="scaled rotation"):
        SimMapping.from_dict({"linear": [[0.001, 0], [0, 0.002]]})
    m = SimMapping.from_dict({"linear": [[0, -0.002], [0.002, 0]]})
    assert math.isclose(m.scale, 0.002) and math.isclose(m.rotation, math.pi / 2)
    assert math.isclose(SimMapping.from_dict({"rotation_deg": 90}).rotation, math.pi / 2)
