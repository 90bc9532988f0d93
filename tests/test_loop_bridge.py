"""The bridge's two halves, each on its own (no cameras, perception or policy):
the Observer (world poses -> sim state) and the Commander (sim target -> joints)."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from policy.pushl.task import observation_from_state
from s2r.defaults import default_rig
from s2r.loop.command import Commander
from s2r.loop.observation import Observer
from s2r.robot.ik import PusherIK
from s2r.robot.kinematics import get_kinematics
from s2r.robot.safety import SafetyConfig, SafetyEnvelope
from transforms.rigid import apply
from transforms.sim_mapping import SimMapping

STATE = np.array([200.0, 300.0, 0.3, 330.0, 180.0, -1.0, 256.0, 420.0])
#: A mapping with every part non-trivial: rotated, scaled, offset.
TURNED = SimMapping(scale=0.0009, rotation=0.4, sim_origin=(250.0, 260.0), offset_xy=(0.01, -0.02), push_height=0.02)


def _estimates(mapping: SimMapping, state, lost=()):
    return {
        b: SimpleNamespace(found=b not in lost, pose2d=mapping.sim_to_world_pose2d(state[3 * k : 3 * k + 3]))
        for k, b in enumerate(("L0", "L1"))
    }


# -- Observer ------------------------------------------------------------------------------
@pytest.mark.parametrize("mapping", [SimMapping(), TURNED], ids=["default", "turned"])
def test_observer_maps_world_poses_to_the_sim_state(mapping):
    obs = Observer(mapping)
    state, found, status = obs.update(_estimates(mapping, STATE), STATE[6:8])
    assert status == "" and found == {"L0": True, "L1": True}
    assert np.allclose(state, STATE, atol=1e-9)
    assert np.allclose(obs.observation(state), observation_from_state(STATE), atol=1e-9)


def test_observer_holds_a_lost_block_then_gives_up():
    m = SimMapping()
    obs = Observer(m, max_lost_steps=2)
    first, _, _ = obs.update(_estimates(m, STATE), STATE[6:8])
    moved = STATE.copy()
    moved[3:6] += (10.0, -5.0, 0.2)
    for n in (1, 2):
        state, found, status = obs.update(_estimates(m, moved, lost=("L1",)), STATE[6:8])
        assert status == "" and found == {"L0": True, "L1": False}
        assert np.allclose(state[3:6], first[3:6])  # the last seen pose is held
        assert obs.lost_total == {"L0": 0, "L1": n}
    _, _, status = obs.update(_estimates(m, moved, lost=("L1",)), STATE[6:8])
    assert status == "blocks lost: L1"
    obs.reset()
    _, _, status = obs.update(_estimates(m, STATE, lost=("L0",)), STATE[6:8])
    assert status == "block L0 not found in the first frame"


def test_observer_accumulates_the_truth_errors():
    m = SimMapping()
    obs = Observer(m)
    assert obs.perception_error() == {}
    truth = STATE.copy()
    truth[0] += 3.0  # 3 units = 3 mm
    truth[5] = STATE[5] + 2 * math.pi + math.radians(0.5)  # wrapped: 0.5 degrees
    obs.update(_estimates(m, STATE), STATE[6:8], truth)
    obs.update(_estimates(m, STATE, lost=("L1",)), STATE[6:8], truth)  # a lost block adds no error
    # per found block and step, in found order: L0, L1, then L0 alone
    assert np.allclose(obs.err_mm, [3.0, 0.0, 3.0]) and np.allclose(obs.err_deg, [0.0, 0.5, 0.0])
    assert obs.perception_error()["trans_err_mm_median"] == pytest.approx(3.0)


# -- Commander -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def robot_parts():
    rig = default_rig()
    kin = get_kinematics(rig.tcp_offset_m)
    return rig, kin, PusherIK(kin=kin)


def _commander(robot_parts, mapping=None, **safety):
    rig, kin, ik = robot_parts
    mapping = mapping or rig.sim_mapping
    env = SafetyEnvelope(SafetyConfig(workspace=rig.workspace, mode="clamp", **safety), T_world_base=rig.T_world_base)
    return Commander(mapping, rig.T_world_base, kin, ik, env)


@pytest.mark.parametrize("mapping", [SimMapping(), TURNED], ids=["default", "turned"])
def test_round_trip_sim_target_commander_fk_observer(robot_parts, mapping):
    """sim target -> Commander (world, safety, base, IK) -> joints -> FK -> the Observer's mapping -> sim."""
    rig, kin, ik = robot_parts
    cmd = _commander(robot_parts, mapping, max_tip_speed_mps=10.0, max_tip_step_m=1.0, max_joint_step_rad=3.0,
                     max_joint_speed=3.0)
    q0 = cmd.cold_q(STATE[6:8])
    cmd.reset(q0)
    observer = Observer(mapping)
    tol_uv = ik.config.pos_tol_m / mapping.scale  # the IK's position tolerance, in sim units
    for target in ([256.0, 420.0], [270.0, 400.0], [300.0, 350.0]):
        q_cmds, clamped = cmd.joints(np.repeat([target], 10, axis=0), q0, t=0.0)
        assert not clamped and q_cmds.shape == (10, 6)
        tip_world = apply(rig.T_world_base, kin.pusher_fk(q_cmds[-1])[:3, 3])
        assert tip_world[2] == pytest.approx(mapping.push_height, abs=ik.config.pos_tol_m)
        assert np.allclose(observer.mapping.world_to_sim_xy(tip_world[:2]), target, atol=tol_uv)
        assert np.allclose(cmd.pusher_uv(q_cmds[-1]), target, atol=tol_uv)
        state, _, _ = observer.update(_estimates(mapping, STATE), cmd.pusher_uv(q_cmds[-1]))
        assert np.allclose(state[6:8], target, atol=tol_uv)
        q0 = q_cmds[-1]


def test_cold_q_puts_the_tip_on_the_sim_point(robot_parts):
    cmd = _commander(robot_parts)
    for uv in ([256.0, 256.0], [100.0, 450.0], [420.0, 90.0]):
        assert np.allclose(cmd.pusher_uv(cmd.cold_q(uv)), uv, atol=1e-2)


def test_waypoints_follow_the_pd_law_or_repeat_the_target(robot_parts):
    cmd = _commander(robot_parts)
    cmd.reset(cmd.cold_q(STATE[6:8]))
    wps = cmd.waypoints([266.0, 410.0], STATE[6:8])
    assert wps.shape == (10, 2)
    assert np.linalg.norm(wps[0] - STATE[6:8]) < np.linalg.norm(wps[-1] - STATE[6:8])  # it accelerates
    cmd2 = Commander(cmd.mapping, cmd.T_world_base, cmd.kin, cmd.ik, cmd.safety, emulate_pusher=False)
    cmd2.reset(cmd.cold_q(STATE[6:8]))
    assert np.array_equal(cmd2.waypoints([266.0, 410.0], STATE[6:8]), np.repeat([[266.0, 410.0]], 10, axis=0))


def test_a_clamped_step_restarts_the_pusher_emulation_from_the_commands(robot_parts):
    cmd = _commander(robot_parts)
    q0 = cmd.cold_q(STATE[6:8])
    cmd.reset(q0)
    q_cmds, clamped = cmd.joints(cmd.waypoints([456.0, 420.0], STATE[6:8]), q0, t=0.0)
    assert clamped
    assert np.allclose(cmd.pusher.p, cmd.pusher_uv(q_cmds[-1])) and not cmd.pusher.v.any()
    tips = [apply(cmd.T_world_base, cmd.kin.pusher_fk(q)[:3, 3]) for q in np.vstack([q0, q_cmds])]
    speeds = np.linalg.norm(np.diff(tips, axis=0), axis=1) / 0.01
    assert speeds.max() <= cmd.safety.config.max_tip_speed_mps + 1e-3


def test_send_splits_the_step_over_the_commands():
    sent = []
    robot = SimpleNamespace(servo_q=lambda q, d: sent.append((np.asarray(q).copy(), d)))
    q = np.arange(30.0).reshape(5, 6)
    Commander.send(robot, q, 0.1, realtime=False)
    assert [d for _, d in sent] == [0.1 / 5] * 5 and np.array_equal(np.array([s for s, _ in sent]), q)


# -- the real-table path imports no simulator ---------------------------------------------
def test_the_real_table_path_imports_no_simulator():
    code = """
import sys
import numpy as np
import s2r.cli, s2r.commands.run, s2r.loop.real, s2r.loop.runner, s2r.loop.cameras, s2r.loop.rerun_log
import perception.estimator, policy.diffusion.runtime, s2r.robot.interfaces
from s2r.loop.plan import Planner
from policy.pushl.task import observation_from_state, reset_state

class Learned:  # a learned policy reads only the observation
    uses_env = False
    def reset(self): pass
    def act(self, obs, env):
        assert env is None
        return np.zeros((4, 2))

p = Planner(Learned())
p.reset()
s = reset_state(100000)
p.target(s, observation_from_state(s))

import s2r.commands.run as run  # the CLI's dispatch to the real / playback scene
run._run_real = lambda args: 0
assert s2r.cli.main(["run", "--scene", "playback"]) == 0
bad = [m for m in ("pymunk", "mujoco") if m in sys.modules]
assert not bad, bad
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parent.parent)
    assert r.returncode == 0, r.stderr


# -- real-table assembly helpers ----------------------------------------------------------
def test_start_height_check(robot_parts):
    from s2r.core.errors import S2RError
    from s2r.loop.real import check_start_height

    rig, kin, _ = robot_parts
    cmd = _commander(robot_parts)
    check_start_height(rig, kin, cmd.cold_q([256.0, 300.0]))  # at push height: no error
    high = replace(rig.sim_mapping, push_height=rig.sim_mapping.push_height + 0.02)
    q_high = Commander(high, rig.T_world_base, kin, cmd.ik, None).cold_q([256.0, 300.0])
    with pytest.raises(S2RError, match="jog it down"):
        check_start_height(rig, kin, q_high)


def test_parse_serials():
    from s2r.commands._util import parse_serials
    from s2r.core.errors import S2RError

    assert parse_serials(" cam0=123, cam1 = 456,") == {"cam0": "123", "cam1": "456"}
    with pytest.raises(S2RError, match="NAME=SERIAL"):
        parse_serials("cam0:123")
