"""The closed loop with fake cameras / perception / robot (no rendering): its bookkeeping."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from s2r.defaults import default_rig
from s2r.loop.command import Commander
from s2r.loop.runner import ClosedLoop, LoopConfig
from s2r.recording import CameraFrame, MultiViewFrame
from s2r.robot.ik import PusherIK
from s2r.robot.kinematics import get_kinematics
from s2r.robot.safety import SafetyConfig, SafetyEnvelope
from transforms.rigid import apply

STATE = np.array([200.0, 300.0, 0.3, 330.0, 180.0, -1.0, 256.0, 420.0])


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


class KinematicRobot:
    """Joints follow commands exactly; time advances with the commanded durations."""

    def __init__(self, q, clock):
        self.q = np.asarray(q, float)
        self.clock = clock
        self.sent = []

    def get_q(self):
        return self.q.copy()

    def servo_q(self, q, duration):
        self.q = np.asarray(q, float).copy()
        self.sent.append(self.q)
        self.clock.t += duration


class Cameras:
    def __init__(self, clock, ages):
        self.clock, self.ages, self.n = clock, list(ages), 0

    def capture(self):
        age = self.ages.pop(0) if self.ages else 0.0
        v = CameraFrame(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.uint16), 0.001, self.clock() - age)
        self.n += 1
        return MultiViewFrame(self.n, self.clock() - age, {"cam0": v})


class Perception:
    """Reports the true block poses (world pose2d), with scheduled dropouts."""

    def __init__(self, mapping, lost_schedule=None):
        self.mapping = mapping
        self.calls = 0
        self.lost = lost_schedule or {}

    def estimate(self, frame):
        self.calls += 1
        out = {}
        for k, b in enumerate(("L0", "L1")):
            found = self.calls not in self.lost.get(b, ())
            pose = self.mapping.sim_to_world_pose2d(STATE[3 * k : 3 * k + 3])
            out[b] = SimpleNamespace(found=found, pose2d=pose if found else np.full(3, np.nan))
        return out


class FixedPolicy:
    def __init__(self, target):
        self.target = np.asarray(target, float)
        self.obs = []

    def reset(self):
        self.obs.clear()

    def act(self, obs, env):
        self.obs.append(np.asarray(obs).copy())
        return self.target


@pytest.fixture(scope="module")
def parts():
    rig = default_rig()
    kin = get_kinematics(rig.tcp_offset_m)
    ik = PusherIK(kin=kin)
    q0 = Commander(rig.sim_mapping, rig.T_world_base, kin, ik, safety=None).cold_q(STATE[6:8])
    return rig, kin, ik, q0


def _loop(parts, target, ages=(), lost=None, steps=5, mode="clamp", **cfg):
    rig, kin, ik, q0 = parts
    clock = Clock()
    robot = KinematicRobot(q0, clock)
    policy = FixedPolicy(target)
    safety = SafetyEnvelope(SafetyConfig(workspace=rig.workspace, mode=mode), T_world_base=rig.T_world_base)
    loop = ClosedLoop(rig, Cameras(clock, ages), robot, Perception(rig.sim_mapping, lost), policy, ik, kin, safety,
                      LoopConfig(max_steps=steps, stop_on_success=False, **cfg), clock=clock)
    return loop, robot, policy, safety


def test_pusher_in_observation_comes_from_fk_and_reaches_target(parts):
    loop, robot, policy, _ = _loop(parts, target=(266.0, 410.0), steps=20)
    out = loop.run_episode()
    assert out.steps == 20 and out.clamped_commands == 0
    assert np.allclose(policy.obs[0][28:30], STATE[6:8], atol=1e-6)  # FK of the start joints
    # the arm followed the emulated sim pusher: after 2 s of PD it sits on the target
    assert np.allclose(loop.commander.pusher_uv(robot.get_q()), (266.0, 410.0), atol=0.05)
    # the block keypoints in the observation are the perceived poses mapped to sim
    from policy.pushl.task import observation_from_state

    assert np.allclose(policy.obs[0][:28], observation_from_state(STATE)[:28], atol=1e-9)
    assert out.latency["loop"]["count"] == 20


def test_stale_frames_are_not_acted_on(parts):
    loop, robot, policy, _ = _loop(parts, target=(266.0, 410.0), ages=(0.0, 1.0, 1.0, 0.0), steps=3)
    out = loop.run_episode()
    assert out.stale_frames == 2
    assert out.steps == 3
    assert len(robot.sent) == 3 * 10  # only the fresh frames produced commands


def test_lost_block_holds_last_pose_then_gives_up(parts):
    loop, _, policy, _ = _loop(parts, target=(256.0, 420.0), lost={"L1": {2, 3}}, steps=5)
    out = loop.run_episode()
    assert out.lost_block_steps == {"L0": 0, "L1": 2}
    assert all(np.allclose(o[:28], policy.obs[0][:28]) for o in policy.obs)
    loop, _, _, _ = _loop(parts, target=(256.0, 420.0), lost={"L0": set(range(2, 20))}, steps=30, max_lost_steps=3)
    out = loop.run_episode()
    assert out.status.startswith("blocks lost: L0") and out.steps == 4


def test_fast_target_is_clamped_to_the_speed_limit(parts):
    rig = parts[0]
    loop, robot, _, safety = _loop(parts, target=(256.0 + 200.0, 420.0), steps=3)
    out = loop.run_episode()
    assert out.clamped_commands == 3
    tips = [apply(rig.T_world_base, loop.commander.kin.pusher_fk(q)[:3, 3]) for q in robot.sent]
    speeds = np.linalg.norm(np.diff(tips, axis=0), axis=1) / 0.01
    assert speeds.max() <= safety.config.max_tip_speed_mps + 1e-3


def test_refuse_mode_stops_with_a_clear_message(parts):
    from s2r.core.errors import SafetyError

    loop, _, _, _ = _loop(parts, target=(256.0 + 200.0, 420.0), steps=3, mode="refuse")
    with pytest.raises(SafetyError, match="pusher speed .* m/s > maximum"):
        loop.run_episode()
