"""The closed loop, one control step at a time: capture -> observe -> plan -> command ->
send -> score.

- capture: a multi-view frame from the camera source; perception estimates the block
  poses in ``world``;
- observe (:class:`s2r.loop.observation.Observer`): world poses -> the sim-frame state
  and observation;
- plan (:class:`s2r.loop.plan.Planner`): the policy's next target (a new chunk when the
  last is used up);
- command (:class:`s2r.loop.command.Commander`): pusher emulation (the sim's PD law,
  10 substeps) -> world -> safety -> base -> IK (warm) -> joint checks;
- send: the joint commands to the robot; score: the true (synthetic) or perceived state.

The pusher position in the observation comes from the robot's joints through FK,
never from vision. A frame older than ``max_frame_age_s`` is not acted on: the robot
holds and the loop captures again. Every stage's latency is recorded; the loop
latency is perception + observation + policy + IK (rendering / capture and robot
motion excluded). After a step's score, an optional ``after_step`` hook may change the
world before the next capture (scripted perturbations, :mod:`s2r.loop.perturbation`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from policy.pushl.task import evaluate_poses
from s2r.core.errors import S2RError
from s2r.loop.cameras import EndOfStream
from s2r.loop.command import Commander, RobotLike
from s2r.loop.latency import StageTimer
from s2r.loop.observation import Observer
from s2r.loop.plan import Planner
from s2r.recording import MultiViewFrame
from transforms.rig import Rig

log = logging.getLogger("s2r.loop")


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
    #: The true state when this step's frame was captured (synthetic), sim units.
    capture_state: NDArray[np.float64] | None = None
    #: Score (SPEC 3) of the true (synthetic) or perceived (real) state at the step's end.
    reward: float = 0.0
    success: bool = False
    #: What happened between this step and the next (perturbations: ``after_step``'s events).
    events: list[Any] = field(default_factory=list)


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
    #: Perturbation events (dicts, :mod:`s2r.loop.perturbation`); None when none were scheduled.
    perturbations: list[dict[str, Any]] | None = None

    def summary(self) -> dict[str, Any]:
        extra = {} if self.perturbations is None else {"perturbations": self.perturbations}
        return extra | {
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
        after_step: optional callback ``(record) -> events`` run after each step's scoring
            unless the episode ends there (scripted perturbations: it may move the blocks
            of a synthetic table; the next frame shows them); its events go to
            ``record.events`` before ``on_step`` sees the record.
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
        after_step: Callable[[StepRecord], list[Any]] | None = None,
    ) -> None:
        if rig.T_world_base is None:
            raise S2RError(f"{rig.source}: the rig has no robot.T_world_base: calibrate the robot base first")
        self.rig, self.cameras, self.robot, self.estimator = rig, cameras, robot, estimator
        self.config = c = config or LoopConfig()
        self.clock, self.truth, self.on_step, self.after_step = clock, truth, on_step, after_step
        self.observer = Observer(rig.sim_mapping, c.max_lost_steps)
        self.planner = Planner(policy)
        self.commander = Commander(rig.sim_mapping, rig.T_world_base, kinematics, ik, safety,
                                   control_dt=c.control_dt, emulate_pusher=c.emulate_pusher)
        self.timer = StageTimer()
        #: True for robots that stream in the background and return from servo_q at once
        #: (the real UR5e): the loop then paces the 100 Hz waypoints in wall-clock time.
        self.realtime = bool(getattr(getattr(robot, "config", None), "threaded", False))

    def run_episode(self) -> EpisodeOutcome:
        """One episode from the robot's current joints, until success (when
        ``stop_on_success``), ``max_steps`` or a stop condition (see ``status``)."""
        cfg, timer = self.config, self.timer
        self.planner.reset()
        if hasattr(self.estimator, "reset"):
            self.estimator.reset()
        self.observer.reset()
        self.commander.reset(np.asarray(self.robot.get_q(), dtype=float))
        out = EpisodeOutcome(success=False, steps=0, max_reward=0.0, final_reward=0.0, status="max_steps")
        while out.steps < cfg.max_steps:
            try:
                with timer.stage("capture"):
                    frame: MultiViewFrame = self.cameras.capture()
            except EndOfStream as exc:
                log.info("%s", exc)
                out.status = "end_of_stream"
                break
            if self._stale(frame, out):
                if out.stale_frames > 50:
                    out.status = "stale_frames"
                    break
                continue
            truth = self.truth() if self.truth is not None else None
            t_loop0 = time.perf_counter()
            with timer.stage("perception"):
                est = self.estimator.estimate(frame)
            with timer.stage("observation"):
                q = np.asarray(self.robot.get_q(), dtype=float)
                agent = self.commander.pusher_uv(q)
                state, found, status = self.observer.update(est, agent, truth)
                if status:
                    out.status = status
                    break
                obs = self.observer.observation(state)
            with timer.stage("policy"):
                target = self.planner.target(state, obs)
            with timer.stage("ik"):
                q_cmds, clamped = self.commander.joints(self.commander.waypoints(target, agent), q, self.clock())
            timer.add("loop", (time.perf_counter() - t_loop0) * 1e3)
            with timer.stage("robot"):
                self.commander.send(self.robot, q_cmds, cfg.control_dt, self.realtime)
            out.steps += 1
            out.clamped_commands += int(clamped)
            true_state = None if self.truth is None else np.asarray(self.truth()).copy()
            rec = StepRecord(out.steps, frame.stamp, state.copy(), target.copy(), found, clamped, true_state,
                             None if truth is None else np.asarray(truth, dtype=float).copy())
            out.records.append(rec)
            rec.reward, rec.success = self._score(state if true_state is None else true_state, out)
            done = rec.success and cfg.stop_on_success
            if self.after_step is not None and not done and out.steps < cfg.max_steps:
                rec.events = list(self.after_step(rec))
            if self.on_step is not None:
                self.on_step(rec, frame, est)
            if done:
                break
        out.status = "success" if out.success else out.status
        out.latency = timer.summary()
        out.lost_block_steps = dict(self.observer.lost_total)
        out.perception_error = self.observer.perception_error()
        return out

    def _stale(self, frame: MultiViewFrame, out: EpisodeOutcome) -> bool:
        """Is the frame too old (by the loop's clock) to act on? Counts it in ``out``."""
        age = self.clock() - frame.stamp
        if age <= self.config.max_frame_age_s:
            return False
        out.stale_frames += 1
        log.warning("frame %d is %.3f s old (> %.3f s): not acted on", frame.index, age, self.config.max_frame_age_s)
        return True

    @staticmethod
    def _score(state: NDArray[np.float64], out: EpisodeOutcome) -> tuple[float, bool]:
        """Score the block poses of ``state`` (8,) into ``out``; (reward, success)."""
        score = evaluate_poses(np.asarray(state)[:6].reshape(2, 3))
        out.max_reward = max(out.max_reward, float(score["reward"]))
        out.final_reward = float(score["reward"])
        out.success |= bool(score["success"])
        return float(score["reward"]), bool(score["success"])
