"""The closed loop, one control step at a time.

capture -> perception -> sim-frame observation -> policy (a new chunk when the last is
used up) -> pusher emulation (the sim's PD law, 10 substeps) -> world -> safety ->
base -> IK (warm) -> joint checks -> robot.

The pusher position in the observation comes from the robot's joints through FK,
never from vision. A frame older than ``max_frame_age_s`` is not acted on: the robot
holds and the loop captures again. Every stage's latency is recorded; the loop
latency is perception + observation + policy + IK (rendering / capture and robot
motion excluded).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from policy.pushl.env import PushLEnv, observation_from_state
from s2r.core.errors import S2RError, SafetyError
from s2r.loop.cameras import EndOfStream
from s2r.loop.latency import StageTimer
from s2r.loop.pusher_model import PusherModel, PusherModelConfig
from s2r.recording import MultiViewFrame
from transforms.blocks import BLOCK_NAMES
from transforms.rig import Rig
from transforms.rigid import apply, invert

log = logging.getLogger("s2r.loop")


class RobotLike(Protocol):
    def get_q(self) -> NDArray[np.float64]: ...

    def servo_q(self, q: ArrayLike, duration: float) -> None: ...


@dataclass
class LoopConfig:
    """Closed-loop settings.

    Attributes:
        max_steps: control steps per episode (the seed's protocol: 500).
        control_dt: control period (s); the sim's 10 Hz.
        max_frame_age_s: frames older than this (s, by the loop's clock) are not acted on.
        max_lost_steps: a block may be lost this many consecutive steps (its last pose
            is held); longer ends the episode with an error status.
        stop_on_success: end the episode as soon as the true (synthetic) or perceived
            (real) state succeeds.
        emulate_pusher: stream the sim's PD pusher path (True) or the raw targets.
    """

    max_steps: int = 500
    control_dt: float = 0.1
    max_frame_age_s: float = 0.25
    max_lost_steps: int = 10
    stop_on_success: bool = True
    emulate_pusher: bool = True


@dataclass
class StepRecord:
    """What happened at one control step (sim units unless noted)."""

    step: int
    stamp: float
    perceived_state: NDArray[np.float64]
    target: NDArray[np.float64]
    found: dict[str, bool]
    clamped: bool
    true_state: NDArray[np.float64] | None = None


@dataclass
class EpisodeOutcome:
    """Result of one closed-loop episode."""

    success: bool
    steps: int
    max_reward: float
    final_reward: float
    status: str
    records: list[StepRecord] = field(default_factory=list)
    latency: dict[str, dict[str, float]] = field(default_factory=dict)
    clamped_commands: int = 0
    stale_frames: int = 0
    lost_block_steps: dict[str, int] = field(default_factory=dict)
    perception_error: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        return {
            "success": self.success,
            "steps": self.steps,
            "max_reward": self.max_reward,
            "final_reward": self.final_reward,
            "status": self.status,
            "clamped_commands": self.clamped_commands,
            "stale_frames": self.stale_frames,
            "lost_block_steps": self.lost_block_steps,
            "perception_error": self.perception_error,
            "latency": self.latency,
        }


class ClosedLoop:
    """Runs a Push-L policy against cameras + a robot through perception and IK.

    Args:
        rig: cameras, ``T_world_base``, sim mapping, workspace.
        cameras: a camera source (``capture() -> MultiViewFrame``).
        robot: ``get_q()`` / ``servo_q(q, duration)``.
        estimator: ``estimate(frame) -> {block: BlockEstimate}`` (perception).
        policy: the Push-L policy protocol (``reset()``, ``act(obs, env)``).
        ik: ``solve(target_base, q_init) -> IKResult`` (:class:`s2r.robot.ik.PusherIK`).
        kinematics: ``pusher_fk(q) -> T_base_pusher``.
        safety: :class:`s2r.robot.safety.SafetyEnvelope`.
        clock: the loop's clock (s); the synthetic table's simulated time, or ``time.time``.
        truth: optional callable giving the true sim state (8,) for scoring/diagnostics.
        on_step: optional callback ``(record, frame, estimates)`` (e.g. rerun logging).
    """

    def __init__(
        self,
        rig: Rig,
        cameras: Any,
        robot: RobotLike,
        estimator: Any,
        policy: Any,
        ik: Any,
        kinematics: Any,
        safety: Any,
        config: LoopConfig | None = None,
        clock: Callable[[], float] = time.time,
        truth: Callable[[], NDArray[np.float64]] | None = None,
        on_step: Callable[..., None] | None = None,
    ) -> None:
        if rig.T_world_base is None:
            raise S2RError(f"{rig.source}: the rig has no robot.T_world_base: calibrate the robot base first")
        self.rig, self.cameras, self.robot = rig, cameras, robot
        self.estimator, self.policy, self.ik, self.kin, self.safety = estimator, policy, ik, kinematics, safety
        self.config = config or LoopConfig()
        self.clock, self.truth, self.on_step = clock, truth, on_step
        self.mapping = rig.sim_mapping
        self.T_world_base = rig.T_world_base
        self.T_base_world = invert(rig.T_world_base)
        self.pusher = PusherModel(PusherModelConfig(dt=self.config.control_dt / 10))
        self.plan_env = PushLEnv()
        self.timer = StageTimer()
        #: True for robots that stream in the background and return from servo_q at once
        #: (the real UR5e): the loop then paces the 100 Hz waypoints in wall-clock time.
        self.realtime = bool(getattr(getattr(robot, "config", None), "threaded", False))

    # -- pieces ----------------------------------------------------------------------------
    def pusher_sim(self, q: ArrayLike) -> NDArray[np.float64]:
        """Pusher tip (u, v) in sim units from joint angles (FK -> base -> world -> sim)."""
        p_base = self.kin.pusher_fk(q)[:3, 3]
        return self.mapping.world_to_sim_xy(apply(self.T_world_base, p_base)[:2])

    def joints_for_sim_point(self, uv: ArrayLike, q_init: ArrayLike | None) -> NDArray[np.float64]:
        """IK for a sim point at push height (cold when ``q_init`` is None)."""
        p_world = self.mapping.sim_to_world_point(np.asarray(uv, dtype=float))
        p_base = apply(self.T_base_world, p_world)
        return self.ik.solve(p_base, q_init).q

    # -- episode ---------------------------------------------------------------------------
    def run_episode(self) -> EpisodeOutcome:
        from policy.pushl.env import evaluate_poses

        cfg = self.config
        self.policy.reset()
        if hasattr(self.estimator, "reset"):
            self.estimator.reset()
        if hasattr(self.safety, "reset"):
            self.safety.reset()
        q = np.asarray(self.robot.get_q(), dtype=float)
        self.pusher.reset(self.pusher_sim(q))
        queue: list[NDArray[np.float64]] = []
        last_pose: dict[str, NDArray[np.float64]] = {}
        lost_run = {b: 0 for b in BLOCK_NAMES}
        lost_total = {b: 0 for b in BLOCK_NAMES}
        records: list[StepRecord] = []
        clamped = stale = 0
        max_reward, final_reward, success, status = 0.0, 0.0, False, "max_steps"
        err_t, err_yaw = [], []
        step = 0
        while step < cfg.max_steps:
            try:
                with self.timer.stage("capture"):
                    frame: MultiViewFrame = self.cameras.capture()
            except EndOfStream as exc:
                log.info("%s", exc)
                status = "end_of_stream"
                break
            age = self.clock() - frame.stamp
            if age > cfg.max_frame_age_s:
                stale += 1
                log.warning("frame %d is %.3f s old (> %.3f s): not acted on", frame.index, age, cfg.max_frame_age_s)
                if stale > 50:
                    status = "stale_frames"
                    break
                continue
            true_at_capture = self.truth() if self.truth is not None else None
            t_loop0 = time.perf_counter()
            with self.timer.stage("perception"):
                est = self.estimator.estimate(frame)
            with self.timer.stage("observation"):
                q = np.asarray(self.robot.get_q(), dtype=float)
                agent = self.pusher_sim(q)
                state = np.zeros(8)
                found = {}
                for k, b in enumerate(BLOCK_NAMES):
                    e = est.get(b)
                    ok = e is not None and bool(e.found)
                    found[b] = ok
                    if ok:
                        last_pose[b] = self.mapping.world_to_sim_pose2d(e.pose2d)
                        lost_run[b] = 0
                    else:
                        lost_run[b] += 1
                        lost_total[b] += 1
                    if b not in last_pose:
                        status = f"block {b} not found in the first frame"
                        break
                    state[3 * k : 3 * k + 3] = last_pose[b]
                if status.startswith("block"):
                    break
                if max(lost_run.values()) > cfg.max_lost_steps:
                    status = "blocks lost: " + ", ".join(b for b, n in lost_run.items() if n > cfg.max_lost_steps)
                    break
                state[6:8] = agent
                obs = observation_from_state(state)
                if true_at_capture is not None:
                    for k, b in enumerate(BLOCK_NAMES):
                        if found[b]:
                            d = state[3 * k : 3 * k + 2] - true_at_capture[3 * k : 3 * k + 2]
                            err_t.append(float(np.linalg.norm(d)) * self.mapping.scale * 1e3)
                            dy = (state[3 * k + 2] - true_at_capture[3 * k + 2] + math.pi) % (2 * math.pi) - math.pi
                            err_yaw.append(abs(math.degrees(dy)))
            with self.timer.stage("policy"):
                if not queue:
                    self.plan_env.set_state(state)
                    chunk = np.asarray(self.policy.act(obs, self.plan_env), dtype=float).reshape(-1, 2)
                    if len(chunk) == 0:
                        raise S2RError("policy returned an empty action chunk")
                    queue = list(chunk)
                target = np.asarray(queue.pop(0), dtype=float)
            with self.timer.stage("ik"):
                self.pusher.sync(agent)
                wps = self.pusher.waypoints(target) if cfg.emulate_pusher else np.repeat(target[None], 10, axis=0)
                q_cmds = []
                q_prev = q
                step_clamped = False
                t_now = self.clock()
                for i, wp in enumerate(wps):
                    p_world = self.mapping.sim_to_world_point(wp)
                    res = self.safety.check_target_world(p_world, t_now + (i + 1) * cfg.control_dt / len(wps))
                    step_clamped |= bool(res.clamped)
                    p_base = apply(self.T_base_world, res.value)
                    sol = self.ik.solve(p_base, q_prev)
                    jres = self.safety.check_joints(sol.q, None, q_prev)
                    step_clamped |= bool(jres.clamped)
                    q_cmds.append(jres.value)
                    q_prev = jres.value
                if step_clamped:
                    clamped += 1
                    # the emulated pusher follows what is really sent
                    self.pusher.reset(self.pusher_sim(q_prev))
            self.timer.add("loop", (time.perf_counter() - t_loop0) * 1e3)
            with self.timer.stage("robot"):
                dt_wp = cfg.control_dt / len(q_cmds)
                t_wp = time.perf_counter()
                for i, qc in enumerate(q_cmds):
                    self.robot.servo_q(qc, dt_wp)
                    if self.realtime:
                        # a background-streaming robot returns at once: pace the waypoints
                        delay = t_wp + (i + 1) * dt_wp - time.perf_counter()
                        if delay > 0:
                            time.sleep(delay)
            step += 1
            true_state = self.truth() if self.truth is not None else None
            if true_state is not None:
                score = evaluate_poses(np.asarray(true_state)[:6].reshape(2, 3))
            else:
                score = evaluate_poses(state[:6].reshape(2, 3))
            rec = StepRecord(step, frame.stamp, state.copy(), target.copy(), found, step_clamped,
                             None if true_state is None else np.asarray(true_state).copy())
            records.append(rec)
            if self.on_step is not None:
                self.on_step(rec, frame, est)
            max_reward = max(max_reward, float(score["reward"]))
            final_reward = float(score["reward"])
            if score["success"]:
                success = True
                if cfg.stop_on_success:
                    status = "success"
                    break
        return EpisodeOutcome(
            success=success,
            steps=step,
            max_reward=max_reward,
            final_reward=final_reward,
            status=status if not success else "success",
            records=records,
            latency=self.timer.summary(),
            clamped_commands=clamped,
            stale_frames=stale,
            lost_block_steps=lost_total,
            perception_error=_error_summary(err_t, err_yaw),
        )


def _error_summary(err_mm: list[float], err_deg: list[float]) -> dict[str, float]:
    if not err_mm:
        return {}
    a, b = np.asarray(err_mm), np.asarray(err_deg)
    return {
        "trans_err_mm_median": float(np.median(a)),
        "trans_err_mm_p95": float(np.percentile(a, 95)),
        "yaw_err_deg_median": float(np.median(b)),
        "yaw_err_deg_p95": float(np.percentile(b, 95)),
    }
