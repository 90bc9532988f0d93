"""The simulated UR5e of the synthetic scene: IK on the MuJoCo model and a robot twin.

:class:`MujocoTwinRobot` offers the calls a real-robot interface offers (``get_q``,
``servo_q`` ...; joint angles in rad, poses ``T_base_*`` in the controller ``base``
frame) and advances the scene's physics, so the closed loop can run against the
synthetic table. :func:`solve_ik` places a body of the arm (the pusher tip, the
flange or the board) at a world pose by damped least squares on MuJoCo's Jacobians.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.scene.scene import HOME_Q, SynthScene
from transforms.rigid import invert, make_T, rotation_about_z
from transforms.sim_mapping import wrap_angle

#: Joint speed limit (rad/s), 180 deg/s.
QD_MAX = math.pi


def pusher_down_T(p_world: ArrayLike, yaw: float = 0.0) -> NDArray[np.float64]:
    """A pusher / tool pose at ``p_world`` with tool z pointing down (-world z), tool x at
    ``yaw`` about world z."""
    return make_T(rotation_about_z(yaw) @ np.diag([1.0, -1.0, -1.0]), p_world)


def solve_ik(
    scene: SynthScene,
    T_world_target: ArrayLike,
    body: str = "ur_pusher",
    q0: ArrayLike | None = None,
    iters: int = 100,
    tol: float = 1e-6,
    damping: float = 1e-4,
    position_only: bool = False,
) -> tuple[NDArray[np.float64], float]:
    """Joint angles (6,) that put ``body``'s frame at ``T_world_target``; returns (q, error)
    with error = |dp| + |drot| (m + rad) at the end. Does not change the scene's state."""
    m = scene.model
    d = mujoco.MjData(m)
    d.qpos[:] = scene.data.qpos
    bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
    if bid < 0:
        raise ValueError(f"solve_ik: no body '{body}'")
    qa, va = scene._arm_qadr, scene._arm_vadr
    q = np.asarray(q0 if q0 is not None else scene.arm_q(), dtype=float).copy()
    T = np.asarray(T_world_target, dtype=float)
    jp = np.zeros((3, m.nv))
    jr = np.zeros((3, m.nv))
    err = np.inf
    for _ in range(iters):
        d.qpos[qa] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        R = d.xmat[bid].reshape(3, 3)
        ep = T[:3, 3] - d.xpos[bid]
        er = 0.5 * sum(np.cross(R[:, i], T[:3, i]) for i in range(3))
        if position_only:
            er = np.zeros(3)
        err = float(np.linalg.norm(ep) + np.linalg.norm(er))
        if err < tol:
            break
        mujoco.mj_jacBody(m, d, jp, jr, bid)
        J = np.vstack([jp[:, va], jr[:, va]]) if not position_only else jp[:, va]
        e = np.concatenate([ep, er]) if not position_only else ep
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(J.shape[0]), e)
        n = np.linalg.norm(dq)
        if n > 0.5:
            dq *= 0.5 / n
        q = q + dq
    q = wrap_angle(q)
    return q, err


class MujocoTwinRobot:
    """The scene's UR5e behind a robot-like interface.

    ``servo_q(q, dt)`` sets the position-actuator targets to ``q`` (rate-limited to
    ``QD_MAX``) and runs ``dt`` seconds of physics (blocks move when pushed). Poses are in
    the controller ``base`` frame: ``T_base_x = inv(T_world_base) @ T_world_x``.
    """

    def __init__(self, scene: SynthScene, qd_max: float = QD_MAX) -> None:
        if not scene.robot_joints:
            raise ValueError("MujocoTwinRobot needs a scene with the robot (SceneConfig.robot=True)")
        self.scene = scene
        self.qd_max = float(qd_max)
        self.T_world_base = scene.config.resolved_T_world_base()
        self._T_base_world = invert(self.T_world_base)
        self._target = scene.arm_q()
        self._stopped = False

    # -- state ------------------------------------------------------------------------------
    def get_q(self) -> NDArray[np.float64]:
        """Measured joint angles (rad)."""
        return self.scene.arm_q()

    def get_qd(self) -> NDArray[np.float64]:
        """Measured joint velocities (rad/s)."""
        return self.scene.data.qvel[self.scene._arm_vadr].copy()

    def get_T_base_tool0(self) -> NDArray[np.float64]:
        return self._T_base_world @ self.scene.T_world_tool0()

    def get_T_base_pusher(self) -> NDArray[np.float64]:
        b = self.scene._pusher_bid
        d = self.scene.data
        return self._T_base_world @ make_T(d.xmat[b].reshape(3, 3), d.xpos[b])

    def is_protective_stopped(self) -> bool:
        return False

    @property
    def time(self) -> float:
        return float(self.scene.data.time)

    # -- motion ----------------------------------------------------------------------------
    def servo_q(self, q: ArrayLike, dt: float = 0.002) -> None:
        """Track joint target ``q`` (rad) for ``dt`` seconds of simulated time."""
        q = np.asarray(q, dtype=float).reshape(6)
        sc = self.scene
        n = max(1, int(round(dt / sc.model.opt.timestep)))
        step_dt = sc.model.opt.timestep
        for _ in range(n):
            delta = np.clip(q - self._target, -self.qd_max * step_dt, self.qd_max * step_dt)
            self._target = self._target + delta
            sc.set_arm_target(self._target)
            sc.step(1)

    def move_q(self, q: ArrayLike, settle_s: float = 0.2, max_s: float = 10.0) -> None:
        """Move to ``q`` at the speed limit and let it settle."""
        q = np.asarray(q, dtype=float).reshape(6)
        t = 0.0
        while np.max(np.abs(self._target - q)) > 1e-9 and t < max_s:
            self.servo_q(q, 0.02)
            t += 0.02
        self.servo_q(q, settle_s)

    def teleport_q(self, q: ArrayLike) -> None:
        """Set the joints instantly (no physics), holding there."""
        self.scene.set_arm_q(q)
        self._target = np.asarray(q, dtype=float).reshape(6).copy()

    def servo_stop(self) -> None:
        self._target = self.get_q()
        self.scene.set_arm_target(self._target)

    def stop(self) -> None:
        self.servo_stop()
        self._stopped = True

    def home(self) -> NDArray[np.float64]:
        return HOME_Q.copy()
