"""The closed loop on a real table (RealSense + UR5e) or a recording: assembly and the start check.

Nothing here imports a simulator or renderer: with a learned policy the real-table path
loads no physics engine (``tests/test_loop_bridge.py`` checks it); the scripted expert
plans in the Push-L simulation and brings it along.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from s2r.core.errors import S2RError
from s2r.loop.plan import resolve_policy
from s2r.loop.runner import ClosedLoop, LoopConfig
from transforms.rig import Rig
from transforms.rigid import apply


def check_start_height(rig: Rig, kin: Any, q: NDArray[np.float64], tol_m: float = 0.005) -> None:
    """Refuse to start unless the pusher tip (FK of ``q``, rad) is within ``tol_m`` (m) of
    the push height in ``world`` (the loop never descends onto the table by itself: jog
    the pusher down in a free spot first). Raises :class:`S2RError`."""
    tip = apply(rig.T_world_base, kin.pusher_fk(q)[:3, 3])
    z = rig.sim_mapping.push_height
    if abs(tip[2] - z) > tol_m:
        raise S2RError(
            f"the pusher tip is at z = {tip[2]:.4f} m in world, expected the push height {z:.4f} m "
            f"(+- {tol_m * 1000:.0f} mm): jog it down beside the blocks, then start again"
        )


def build_loop(
    rig: Rig,
    cameras: Any,
    robot: Any,
    policy_spec: str,
    clock: Callable[[], float],
    max_steps: int = 500,
    max_frame_age_s: float = 0.25,
    safety_mode: str = "clamp",
    truth: Callable[[], NDArray[np.float64]] | None = None,
    on_step: Callable[..., None] | None = None,
    after_step: Callable[..., list] | None = None,
) -> ClosedLoop:
    """A :class:`ClosedLoop` for any camera source and robot interface: the rig's
    perception, kinematics, IK and a safety envelope in ``safety_mode``."""
    from perception.estimator import BlockPoseEstimator
    from s2r.robot.ik import PusherIK
    from s2r.robot.kinematics import get_kinematics
    from s2r.robot.safety import SafetyConfig, SafetyEnvelope

    kin = get_kinematics(rig.tcp_offset_m)
    return ClosedLoop(
        rig,
        cameras,
        robot,
        BlockPoseEstimator(rig),
        resolve_policy(policy_spec),
        PusherIK(kin=kin),
        kin,
        SafetyEnvelope(SafetyConfig(workspace=rig.workspace, mode=safety_mode), T_world_base=rig.T_world_base),
        LoopConfig(max_steps=max_steps, max_frame_age_s=max_frame_age_s),
        clock=clock,
        truth=truth,
        on_step=on_step,
        after_step=after_step,
    )
