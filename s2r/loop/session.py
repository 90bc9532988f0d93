"""Build and run closed-loop episodes on the synthetic table (``s2r run --scene synthetic``).

One episode: place the blocks and the pusher at an initial Push-L state, put the arm
there by a cold IK solve (:meth:`s2r.loop.command.Commander.cold_q`), then run
:class:`s2r.loop.runner.ClosedLoop` with the synthetic table as camera source and robot,
scored on the table's true state. The real table: :mod:`s2r.loop.real`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from s2r.loop.command import Commander
from s2r.loop.plan import DEFAULT_POLICY, resolve_policy
from s2r.loop.runner import ClosedLoop, EpisodeOutcome, LoopConfig
from s2r.loop.synthetic import SyntheticTable, SyntheticTableConfig

log = logging.getLogger("s2r.loop")

#: Default episode when no seed is given: the first of the seed's test seeds.
DEFAULT_SEED = 100000


@dataclass
class SessionConfig:
    """What ``s2r run --scene synthetic`` runs."""

    policy: str = str(DEFAULT_POLICY)
    physics: str = "pushl"
    sensor_noise: bool = True
    max_steps: int = 500
    cameras: tuple[str, ...] | None = None
    rrd: str | None = None
    noise_seed: int = 0
    #: "vision" (the real pipeline) or "oracle" (true poses, no rendering: diagnostics).
    perception: str = "vision"
    #: Pusher-tip speed limit of the safety envelope (m/s); commands above it are clamped.
    max_tip_speed_mps: float = 1.0
    #: Arm model of the twin: "servo" (exact joint tracking) or "dynamic" (MuJoCo actuators).
    arm: str = "servo"
    #: Render shadows of the key light (realistic; about twice the rendering time).
    shadows: bool = True
    #: Scripted perturbations (:class:`s2r.loop.perturbation.Perturbation`), applied in the
    #: twin's physics in every episode and then seen only through the cameras.
    perturbations: tuple[Any, ...] = ()


class SyntheticSession:
    """A synthetic table, perception, IK, safety and a policy, reused across episodes."""

    def __init__(self, config: SessionConfig | None = None) -> None:
        from perception.estimator import BlockPoseEstimator
        from s2r.robot.ik import PusherIK
        from s2r.robot.kinematics import get_kinematics
        from s2r.robot.safety import SafetyConfig, SafetyEnvelope

        self.config = c = config or SessionConfig()
        self.policy = resolve_policy(c.policy)
        from s2r.scene.config import LightingConfig, LightSpec, SceneConfig

        lights = LightingConfig()
        if not c.shadows:
            lights = LightingConfig(lights=tuple(LightSpec(l.direction, l.diffuse, l.specular, False) for l in lights.lights))
        self.table = SyntheticTable(
            SyntheticTableConfig(physics=c.physics, sensor_noise=c.sensor_noise, seed=c.noise_seed, cameras=c.cameras,
                                 render=c.perception != "oracle", arm=c.arm),
            scene_config=SceneConfig(lighting=lights),
        )
        self.rig = self.table.rig()
        if c.cameras:
            self.rig.cameras = {n: self.rig.cameras[n] for n in c.cameras}
        self.kin = get_kinematics(self.table.scene.tcp_offset_m)
        self.ik = PusherIK(kin=self.kin)
        self.safety = SafetyEnvelope(
            SafetyConfig(workspace=self.rig.workspace, mode="clamp", max_tip_speed_mps=c.max_tip_speed_mps),
            T_world_base=self.rig.T_world_base,
        )
        if c.perception == "oracle":
            from s2r.loop.synthetic import OracleEstimator

            self.estimator = OracleEstimator(self.table)
        else:
            self.estimator = BlockPoseEstimator(self.rig)
        self.loop_config = LoopConfig(max_steps=c.max_steps)
        #: For the start poses (cold IK); each episode's loop has its own.
        self.commander = Commander(self.rig.sim_mapping, self.rig.T_world_base, self.kin, self.ik, self.safety)

    def start(self, state: Sequence[float]) -> None:
        """Put the table at a Push-L state (8,), sim units, with the arm's pusher tip at the
        state's agent position at push height (a cold IK solve)."""
        s = np.asarray(state, dtype=float).reshape(8)
        self.table.reset(s, self.commander.cold_q(s[6:8]))

    def run_episode(self, state: Sequence[float], on_step: Callable[..., None] | None = None) -> EpisodeOutcome:
        """One closed-loop episode from ``state`` (8,), sim units; with ``config.perturbations``
        they are applied to the table's physics at their triggers (the outcome's
        ``perturbations`` report them, recovery included)."""
        self.start(state)
        after_step = sched = None
        events: list = []
        if self.config.perturbations:
            from s2r.loop.perturbation import PerturbationSchedule, apply_due

            sched = PerturbationSchedule(self.config.perturbations)

            def after_step(rec):
                prev = None if rec.capture_state is None else rec.capture_state[6:8]
                evs = apply_due(sched, rec.step, self.table.sim_state(), self.table.mapping, prev, self.table.place_blocks)
                events.extend(evs)
                return evs

        loop = ClosedLoop(
            self.rig,
            self.table,
            self.table.robot,
            self.estimator,
            self.policy,
            self.ik,
            self.kin,
            self.safety,
            self.loop_config,
            clock=self.table.now,
            truth=self.table.sim_state,
            on_step=on_step,
            after_step=after_step,
        )
        out = loop.run_episode()
        if sched is not None:
            from s2r.loop.perturbation import recovery_report

            events.extend(sched.leftovers())
            recs = out.records
            recovery_report(events, [r.reward for r in recs], [r.success for r in recs],
                            [r.perceived_state for r in recs], [r.capture_state for r in recs], self.table.mapping)
            out.perturbations = [e.to_dict() for e in events]
        return out

    def close(self) -> None:
        self.table.close()
