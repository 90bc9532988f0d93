"""Build and run closed-loop episodes on the synthetic table (``s2r run --scene synthetic``).

One episode: place the blocks and the pusher at an initial Push-L state, put the arm
there by a cold IK solve, then run :class:`s2r.loop.runner.ClosedLoop` with the
synthetic table as camera source and robot, scored on the table's true state.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from s2r.defaults import FIXTURES
from s2r.core.errors import S2RError
from s2r.loop.runner import ClosedLoop, EpisodeOutcome, LoopConfig
from s2r.loop.synthetic import SyntheticTable, SyntheticTableConfig

log = logging.getLogger("s2r.loop")

#: The shipped policy checkpoint, the closed loop's default.
DEFAULT_POLICY = FIXTURES / "policy" / "ours.pt"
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


def resolve_policy(spec: str):
    """``"expert"`` or a checkpoint path -> a Push-L policy; a clear error when missing."""
    from policy.pushl.policy import load_policy

    if spec != "expert" and not Path(spec).is_file():
        hint = " (the shipped checkpoint; train one with `s2r policy train` or use --policy expert)" if Path(spec) == DEFAULT_POLICY else ""
        raise S2RError(f"policy checkpoint {spec} does not exist{hint}")
    return load_policy(spec)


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

    def start_q(self, state: NDArray[np.float64]) -> NDArray[np.float64]:
        """Arm joints with the pusher tip at the state's agent position, push height (cold IK)."""
        from transforms.rigid import apply, invert

        p_world = self.rig.sim_mapping.sim_to_world_point(state[6:8])
        p_base = apply(invert(self.rig.T_world_base), p_world)
        return self.ik.solve(p_base, None).q

    def run_episode(self, state: Sequence[float], on_step: Callable[..., None] | None = None) -> EpisodeOutcome:
        s = np.asarray(state, dtype=float).reshape(8)
        self.table.reset(s, self.start_q(s))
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
        )
        return loop.run_episode()

    def close(self) -> None:
        self.table.close()


# --------------------------------------------------------------------------------------------
# Real table (RealSense + UR5e) and recording playback
def parse_serials(text: str) -> dict[str, str]:
    """``"cam0=123,cam1=456"`` -> ``{"cam0": "123", "cam1": "456"}``."""
    out = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        if "=" not in item:
            raise S2RError(f"--serials: expected NAME=SERIAL items separated by commas, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def check_start_height(rig, kin, q: NDArray[np.float64], tol_m: float = 0.005) -> None:
    """Refuse to start unless the pusher tip is at push height (the loop never descends
    onto the table by itself: jog the pusher down in a free spot first)."""
    from transforms.rigid import apply

    tip = apply(rig.T_world_base, kin.pusher_fk(q)[:3, 3])
    z = rig.sim_mapping.push_height
    if abs(tip[2] - z) > tol_m:
        raise S2RError(
            f"the pusher tip is at z = {tip[2]:.4f} m in world, expected the push height {z:.4f} m "
            f"(+- {tol_m * 1000:.0f} mm): jog it down beside the blocks, then start again"
        )


def build_loop(
    rig,
    cameras: Any,
    robot: Any,
    policy_spec: str,
    clock: Callable[[], float],
    max_steps: int = 500,
    max_frame_age_s: float = 0.25,
    safety_mode: str = "clamp",
    truth: Callable[[], NDArray[np.float64]] | None = None,
    on_step: Callable[..., None] | None = None,
) -> ClosedLoop:
    """A :class:`ClosedLoop` for any camera source and robot interface."""
    from perception.estimator import BlockPoseEstimator
    from s2r.robot.ik import PusherIK
    from s2r.robot.kinematics import get_kinematics
    from s2r.robot.safety import SafetyConfig, SafetyEnvelope

    kin = get_kinematics(rig.tcp_offset_m)
    safety = SafetyEnvelope(SafetyConfig(workspace=rig.workspace, mode=safety_mode), T_world_base=rig.T_world_base)
    return ClosedLoop(
        rig,
        cameras,
        robot,
        BlockPoseEstimator(rig),
        resolve_policy(policy_spec),
        PusherIK(kin=kin),
        kin,
        safety,
        LoopConfig(max_steps=max_steps, max_frame_age_s=max_frame_age_s),
        clock=clock,
        truth=truth,
        on_step=on_step,
    )
