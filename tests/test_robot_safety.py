"""Safety envelope: refuse or clamp, with messages naming the limit, value and bound; logging."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from s2r.defaults import default_rig
from s2r.core.errors import SafetyError
from s2r.robot.safety import SafetyConfig, SafetyEnvelope


@pytest.fixture()
def env() -> SafetyEnvelope:
    return SafetyEnvelope.from_rig(default_rig())


@pytest.fixture()
def clamp_env() -> SafetyEnvelope:
    return SafetyEnvelope.from_rig(default_rig(), mode="clamp")


def test_inside_target_passes_unchanged(env: SafetyEnvelope) -> None:
    r = env.check_target_world([0.1, -0.1, 0.015])
    np.testing.assert_allclose(r.value, [0.1, -0.1, 0.015])
    assert not r.clamped and env.log[-1].status == "ok"


def test_refuse_outside_box_names_limit_value_and_bound(env: SafetyEnvelope) -> None:
    with pytest.raises(SafetyError, match=r"workspace x x = 0\.3000 m outside \[-0\.2560, 0\.2560\] m"):
        env.check_target_world([0.3, 0.0, 0.015])
    with pytest.raises(SafetyError, match=r"tip height z = 0\.0010 m outside \[0\.0050, 0\.1000\]"):
        env.check_target_world([0.0, 0.0, 0.001])
    assert [e.status for e in env.log] == ["refused", "refused"]


def test_clamp_into_box(clamp_env: SafetyEnvelope) -> None:
    r = clamp_env.check_target_world([0.3, -0.5, 0.5])
    np.testing.assert_allclose(r.value, [0.256, -0.256, 0.10])
    assert r.clamped and len(r.messages) == 3
    assert clamp_env.log[-1].status == "clamped"


def test_base_keep_out_cylinder() -> None:
    rig = default_rig()
    env = SafetyEnvelope.from_rig(rig, min_base_radius_m=0.40, mode="clamp")
    # the workspace edge nearest the base (world y = +0.256) is 0.294 m from the base axis
    r = env.check_target_world([0.0, 0.25, 0.015])
    pb = env.world_to_base(r.value)
    assert np.hypot(pb[0], pb[1]) == pytest.approx(0.40)
    env2 = SafetyEnvelope.from_rig(rig, min_base_radius_m=0.40)
    with pytest.raises(SafetyError, match=r"distance from the base axis 0\.3000 m < minimum 0\.4000 m"):
        env2.check_target_world([0.0, 0.25, 0.015])


def test_speed_and_step_limits(env: SafetyEnvelope, clamp_env: SafetyEnvelope) -> None:
    env.check_target_world([0.0, 0.0, 0.015], t=0.0)
    with pytest.raises(SafetyError, match=r"pusher speed 0\.400 m/s > maximum 0\.300 m/s"):
        env.check_target_world([0.04, 0.0, 0.015], t=0.1)
    with pytest.raises(SafetyError, match=r"pusher step 0\.1000 m > maximum 0\.0500 m"):
        env.check_target_world([0.1, 0.0, 0.015])
    clamp_env.check_target_world([0.0, 0.0, 0.015], t=0.0)
    r = clamp_env.check_target_world([0.04, 0.0, 0.015], t=0.1)
    np.testing.assert_allclose(r.value, [0.03, 0.0, 0.015])  # 0.3 m/s * 0.1 s
    r = clamp_env.check_target_world([0.2, 0.0, 0.015])
    np.testing.assert_allclose(r.value, [0.08, 0.0, 0.015])  # 5 cm step from 0.03
    clamp_env.reset()
    r = clamp_env.check_target_world([0.2, 0.0, 0.015])
    assert not r.clamped


def test_joint_checks() -> None:
    env = SafetyEnvelope(SafetyConfig(max_joint_speed=1.0, max_joint_step_rad=0.2))
    q0 = np.zeros(6)
    assert not env.check_joints(q0, t=0.0).clamped
    with pytest.raises(SafetyError, match=r"joint 3 = 4\.0000 rad outside its limits \[-3\.1416, 3\.1416\]"):
        env.check_joints([0, 0, 4.0, 0, 0, 0])
    with pytest.raises(SafetyError, match=r"joint 2 speed 1\.500 rad/s > maximum 1\.000 rad/s"):
        env.check_joints([0, 0.15, 0, 0, 0, 0], t=0.1)
    with pytest.raises(SafetyError, match=r"joint 1 step 0\.3000 rad > maximum 0\.2000 rad"):
        env.check_joints([0.3, 0, 0, 0, 0, 0], q_current=q0)
    cenv = SafetyEnvelope(SafetyConfig(max_joint_speed=1.0, max_joint_step_rad=0.2, mode="clamp"))
    cenv.check_joints(q0, t=0.0)
    r = cenv.check_joints([0.0, 0.15, 0.03, 0, 0, 0], t=0.1)
    np.testing.assert_allclose(r.value, [0.0, 0.1, 0.02, 0, 0, 0])  # scaled, same direction
    with pytest.raises(SafetyError, match="exceeds the UR5e limit"):
        SafetyConfig(max_joint_speed=4.0)
    with pytest.raises(SafetyError, match="mode"):
        SafetyConfig(mode="ignore")  # type: ignore[arg-type]


def test_every_command_logged(caplog: pytest.LogCaptureFixture, clamp_env: SafetyEnvelope) -> None:
    with caplog.at_level(logging.DEBUG, logger="s2r.robot.safety"):
        clamp_env.check_target_world([0.0, 0.0, 0.015])
        clamp_env.check_target_world([0.5, 0.0, 0.015])
        clamp_env.check_joints(np.zeros(6))
    assert len(clamp_env.log) == 3
    assert [e.kind for e in clamp_env.log] == ["target", "target", "joints"]
    assert sum("clamped" in r.getMessage() for r in caplog.records) == 1
    assert len(caplog.records) == 3
    assert clamp_env.log[1].requested == [0.5, 0.0, 0.015]


def test_check_target_base_roundtrip(env: SafetyEnvelope) -> None:
    pb = env.world_to_base([0.1, 0.2, 0.02])
    np.testing.assert_allclose(pb, [0.55 - 0.2, 0.1, 0.02], atol=1e-12)
    r = env.check_target_base(pb)
    np.testing.assert_allclose(r.value, pb, atol=1e-12)


def test_check_joints_tip_in_workspace() -> None:
    from s2r.robot.ik import solve_ik_world

    rig = default_rig()
    env = SafetyEnvelope.from_rig(rig, mode="clamp")
    q = solve_ik_world([0.05, 0.05, 0.02], rig.T_world_base).q
    assert not env.check_joints(q, check_tip=True).clamped
    q_out = solve_ik_world([0.35, 0.0, 0.02], rig.T_world_base).q  # reachable, outside the box
    env.reset()
    with pytest.raises(SafetyError, match=r"pusher tip x = 0\.3500 m \(world, from FK\) outside"):
        env.check_joints(q_out, check_tip=True)
