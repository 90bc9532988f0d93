"""The synthetic table for the closed loop: MuJoCo renders the four cameras and moves the
arm; the blocks move by the Push-L physics (default) or by MuJoCo contact physics.

``physics="pushl"`` (default) moves the blocks with the training simulation itself
(:class:`policy.pushl.env.PushLEnv`, pymunk): its pusher follows the tip of the
simulated UR5e substep by substep (10 ms), and the MuJoCo blocks are placed from the
pymunk state for rendering. The loop under test (rendering -> perception -> policy ->
IK -> arm) is then the real one, and block dynamics equal the training dynamics, so
a failure points at the bridge, not at a physics gap.
``physics="mujoco"`` lets MuJoCo's frictional contacts move the blocks instead: a
sim-to-sim gap test.

Frames: ``world`` (metres), the controller ``base`` of the twin at
``scene.config.resolved_T_world_base()``, the sim plane via the rig's SimMapping.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from policy.pushl.env import PushLEnv
from policy.pushl.task import evaluate_poses
from s2r.recording import CameraFrame, MultiViewFrame
from transforms.blocks import BLOCK_NAMES
from transforms.rig import Rig
from transforms.rigid import apply, invert


@dataclass
class SyntheticTableConfig:
    """How the synthetic table behaves.

    Attributes:
        physics: ``"pushl"`` (blocks move by the training simulation) or ``"mujoco"``.
        sensor_noise: apply the D415-like depth model and colour noise to renders.
        seed: seed of the sensor noise.
        cameras: cameras to render (default all four); drop one to test a missing camera.
    """

    physics: Literal["pushl", "mujoco"] = "pushl"
    sensor_noise: bool = True
    #: False skips rendering (frames carry only a stamp): for oracle-perception diagnostics.
    render: bool = True
    #: ``"servo"``: the arm follows each joint command exactly, linearly interpolated over its
    #: duration (a well-tuned servoJ; default). ``"dynamic"``: MuJoCo position actuators
    #: with gravity compensation (lags the command by ~4 mm median at push speeds); always
    #: used with ``physics="mujoco"``, where MuJoCo's contacts must move the blocks.
    arm: Literal["servo", "dynamic"] = "servo"
    seed: int = 0
    cameras: tuple[str, ...] | None = None


class SyntheticTable:
    """MuJoCo scene + twin robot + block physics behind the loop's camera and robot interfaces.

    ``table.cameras`` / ``table.capture()`` are a camera source; ``table.robot`` is a
    robot interface (``get_q``, ``servo_q(q, duration)``); ``table.sim_state()`` is the
    ground-truth Push-L state and ``table.evaluate()`` its score.
    """

    def __init__(self, config: SyntheticTableConfig | None = None, scene_config=None) -> None:
        from s2r.scene.config import SceneConfig
        from s2r.scene.scene import SynthScene
        from s2r.scene.twin import MujocoTwinRobot

        self.config = config or SyntheticTableConfig()
        self.scene = SynthScene(scene_config or SceneConfig())
        self.twin = MujocoTwinRobot(self.scene)
        self.mapping = self.scene.config.mapping
        self.T_world_base = self.scene.config.resolved_T_world_base()
        self.T_base_world = invert(self.T_world_base)
        self.env = PushLEnv()
        self.rng = np.random.default_rng(self.config.seed)
        names = self.config.cameras or tuple(self.scene.camera_names)
        self.cameras = {n: self.scene.camera_model(n) for n in names}
        self.robot = _TableRobot(self)
        self._frames = 0

    # -- set-up ------------------------------------------------------------------------------
    def rig(self) -> Rig:
        """The true rig of the scene (cameras, robot placement, mapping)."""
        return self.scene.rig()

    def reset(self, state: ArrayLike, q_start: ArrayLike) -> None:
        """Start from a Push-L state ``[u0 v0 th0 u1 v1 th1 au av]`` (sim units) with the arm at
        ``q_start`` (rad; its pusher tip should be at (au, av) at push height)."""
        s = np.asarray(state, dtype=float).reshape(8)
        self.twin.teleport_q(q_start)
        self.scene.forward()
        tip_uv = self.mapping.world_to_sim_xy(self.scene.pusher_tip()[:2])
        s = s.copy()
        s[6:8] = tip_uv
        self.env.reset(state=s)
        self._sync_blocks()

    def place_blocks(self, poses_sim) -> NDArray[np.float64]:
        """Move blocks, as a person would, to sim poses ``{block: (u, v, theta)}`` (at rest),
        in the physics that moves them: the pymunk bodies (``physics="pushl"``, then the
        MuJoCo blocks follow) or the MuJoCo free joints (``"mujoco"``, on the table, z = 0).
        The arm and pusher are not touched. Returns the true state (8,) after."""
        if self.config.physics == "pushl":
            from s2r.loop.perturbation import place_blocks_in_env

            place_blocks_in_env(self.env, poses_sim)
            self._sync_blocks()
        else:
            import mujoco

            for name, pose in poses_sim.items():
                self.scene.set_block_pose2d(name, self.mapping.sim_to_world_pose2d(np.asarray(pose, dtype=float)))
            mujoco.mj_forward(self.scene.model, self.scene.data)
        return self.sim_state()

    def _sync_blocks(self) -> None:
        self.scene.set_blocks_from_sim(self.env.get_state()[:6])

    # -- camera source -----------------------------------------------------------------------
    def capture(self) -> MultiViewFrame:
        """Render all cameras now; stamps are the simulated time (s)."""
        t = self.twin.time
        names = list(self.cameras)
        if not self.config.render:
            frame = MultiViewFrame(self._frames, t, {})
            self._frames += 1
            return frame
        if self.config.sensor_noise:
            colors, depths = self.scene.capture(self.rng, cameras=names)
        else:
            colors, depths = {}, {}
            for n in names:
                rgb, z = self.scene.render(n)
                colors[n] = rgb
                depths[n] = np.where(np.isfinite(z) & (z > 0), np.round(z * 1000.0), 0).astype(np.uint16)
        views = {n: CameraFrame(colors[n], depths[n], self.cameras[n].depth_scale, t) for n in names}
        frame = MultiViewFrame(self._frames, t, views)
        self._frames += 1
        return frame

    def now(self) -> float:
        """The table's clock (simulated seconds)."""
        return self.twin.time

    def close(self) -> None:
        self.scene.close()

    # -- truth -------------------------------------------------------------------------------
    def sim_state(self) -> NDArray[np.float64]:
        """Ground-truth Push-L state (8,) (sim units)."""
        if self.config.physics == "pushl":
            return self.env.get_state()
        poses = [self.mapping.world_to_sim_pose2d(self.scene.block_pose2d(n)) for n in BLOCK_NAMES]
        tip = self.mapping.world_to_sim_xy(self.scene.pusher_tip()[:2])
        return np.concatenate([poses[0], poses[1], tip])

    def truth_T_world_block(self) -> dict[str, NDArray[np.float64]]:
        self.scene.forward()
        return self.scene.block_poses()

    def evaluate(self) -> dict:
        """Score of the true block poses (SPEC section 3)."""
        return evaluate_poses(self.sim_state()[:6].reshape(2, 3))

    # -- one physics increment ---------------------------------------------------------------
    def _advance(self, q: NDArray[np.float64], duration: float) -> None:
        dt = self.env.dt
        n = max(1, int(round(duration / dt)))
        q_from = self.twin.get_q()
        for k in range(n):
            if self.config.arm == "servo" and self.config.physics == "pushl":
                self._servo_exact(q_from + (q - q_from) * (k + 1) / n, dt)
            else:
                self.twin.servo_q(q, dt)
            if self.config.physics == "pushl":
                tip = self.mapping.world_to_sim_xy(self.scene.pusher_tip()[:2])
                agent = self.env.agent
                p = agent.position
                agent.velocity = ((tip[0] - p.x) / dt, (tip[1] - p.y) / dt)
                self.env.space.step(dt)
                self._sync_blocks()  # MuJoCo shows (and collides with) the pymunk blocks


    def _servo_exact(self, q: NDArray[np.float64], dt: float) -> None:
        """Move the arm kinematically to ``q`` over ``dt`` (interpolated per physics step)."""
        sc = self.scene
        h = sc.model.opt.timestep
        m = max(1, int(round(dt / h)))
        q0 = self.twin.get_q()
        for i in range(m):
            self.twin.teleport_q(q0 + (q - q0) * (i + 1) / m)
            sc.data.time += h


class OracleEstimator:
    """Perception stand-in that reports the table's true block poses (diagnostics only:
    it separates bridge / policy failures from perception failures)."""

    def __init__(self, table: SyntheticTable) -> None:
        self.table = table

    def reset(self) -> None:
        pass

    def estimate(self, frame: MultiViewFrame) -> dict:
        from types import SimpleNamespace

        s = self.table.sim_state()
        return {
            b: SimpleNamespace(found=True, pose2d=self.table.mapping.sim_to_world_pose2d(s[3 * k : 3 * k + 3]))
            for k, b in enumerate(BLOCK_NAMES)
        }


class _TableRobot:
    """The twin arm as a robot interface whose motion also drives the table's block physics."""

    def __init__(self, table: SyntheticTable) -> None:
        self.table = table

    def get_q(self) -> NDArray[np.float64]:
        return self.table.twin.get_q()

    def servo_q(self, q: ArrayLike, duration: float) -> None:
        """Track ``q`` (rad) for ``duration`` seconds of simulated time."""
        self.table._advance(np.asarray(q, dtype=float).reshape(6), float(duration))

    def stop(self) -> None:
        self.table.twin.stop()

    def close(self) -> None:
        pass
