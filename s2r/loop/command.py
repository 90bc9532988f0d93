"""The bridge's second half: the policy's sim-frame target -> joint commands for the robot.

:class:`Commander` turns one control step's pusher target (u, v; sim units) into the
joint commands that move the real pusher along the path the simulated one would take:

    target -> pusher emulation (the sim's PD law, 10 substeps; :class:`PusherModel`)
           -> per waypoint: sim -> world (SimMapping, push height) -> safety (world)
              -> base (``T_base_world``) -> IK (warm) -> joint checks
           -> robot (``servo_q`` per waypoint)

and back: the pusher tip (u, v) from the joints by FK -> base -> world -> sim.
Frames: SPEC section 1 (``world``, ``base``); sim units and the mapping: SPEC section 2.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.loop.pusher_model import PusherModel, PusherModelConfig
from transforms.rigid import apply, invert
from transforms.sim_mapping import SimMapping


class RobotLike(Protocol):
    def get_q(self) -> NDArray[np.float64]: ...

    def servo_q(self, q: ArrayLike, duration: float) -> None: ...


class Commander:
    """Sim targets -> checked joint commands, and joints -> the pusher in the sim plane.

    Args:
        mapping: the rig's sim <-> world mapping (its ``push_height`` is the tip's z).
        T_world_base: the robot's placement (4x4, metres).
        kinematics: ``pusher_fk(q) -> T_base_pusher`` (:mod:`s2r.robot.kinematics`).
        ik: ``solve(target_base, q_init) -> IKResult`` (:class:`s2r.robot.ik.PusherIK`).
        safety: :class:`s2r.robot.safety.SafetyEnvelope` (world targets, joint commands).
        control_dt: the control period (s); the sim's 10 Hz.
        emulate_pusher: stream the sim's PD pusher path (True) or the raw target, repeated.
        pusher: the PD emulation (default: the task's constants, ``control_dt / 10`` substeps).
    """

    def __init__(
        self,
        mapping: SimMapping,
        T_world_base: ArrayLike,
        kinematics: Any,
        ik: Any,
        safety: Any,
        control_dt: float = 0.1,
        emulate_pusher: bool = True,
        pusher: PusherModel | None = None,
    ) -> None:
        self.mapping = mapping
        self.T_world_base = np.asarray(T_world_base, dtype=float)
        self.T_base_world = invert(self.T_world_base)
        self.kin, self.ik, self.safety = kinematics, ik, safety
        self.control_dt = control_dt
        self.emulate_pusher = emulate_pusher
        self.pusher = pusher or PusherModel(PusherModelConfig(dt=control_dt / PusherModelConfig.substeps))

    def reset(self, q: ArrayLike) -> None:
        """Start an episode at joints ``q`` (rad): the safety envelope forgets its last
        command, the emulated pusher starts at rest at the measured tip."""
        if hasattr(self.safety, "reset"):
            self.safety.reset()
        self.pusher.reset(self.pusher_uv(q))

    def pusher_uv(self, q: ArrayLike) -> NDArray[np.float64]:
        """Pusher tip (u, v) in sim units from joint angles ``q`` (rad): FK -> base -> world -> sim."""
        p_base = self.kin.pusher_fk(q)[:3, 3]
        return self.mapping.world_to_sim_xy(apply(self.T_world_base, p_base)[:2])

    def waypoints(self, target: ArrayLike, measured_uv: ArrayLike) -> NDArray[np.float64]:
        """The pusher path (substeps, 2), sim units, of one control step towards ``target``;
        the emulation first re-synchronises to the measured tip if it drifted."""
        target = np.asarray(target, dtype=float)
        self.pusher.sync(measured_uv)
        if self.emulate_pusher:
            return self.pusher.waypoints(target)
        return np.repeat(target[None], self.pusher.config.substeps, axis=0)

    def joints(self, waypoints: ArrayLike, q: ArrayLike, t: float) -> tuple[NDArray[np.float64], bool]:
        """Joint commands (n, 6), rad, for sim waypoints (n, 2) spread over one control step
        from time ``t`` (s), warm-started at the current joints ``q``; and whether safety
        clamped any of them.

        Per waypoint: sim -> world (push height) -> safety (world, at its time) -> base
        -> IK (warm, from the previous command) -> joint checks. After a clamp the
        emulated pusher restarts from where the commands really leave the tip.
        """
        wps = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        q_cmds = []
        q_prev = np.asarray(q, dtype=float)
        clamped = False
        for i, wp in enumerate(wps):
            p_world = self.mapping.sim_to_world_point(wp)
            res = self.safety.check_target_world(p_world, t + (i + 1) * self.control_dt / len(wps))
            clamped |= bool(res.clamped)
            sol = self.ik.solve(apply(self.T_base_world, res.value), q_prev)
            jres = self.safety.check_joints(sol.q, None, q_prev)
            clamped |= bool(jres.clamped)
            q_cmds.append(jres.value)
            q_prev = jres.value
        if clamped:
            self.pusher.reset(self.pusher_uv(q_prev))
        return np.array(q_cmds).reshape(-1, 6), clamped

    def cold_q(self, uv: ArrayLike) -> NDArray[np.float64]:
        """Joints (rad) with the pusher tip at the sim point ``uv`` at push height: a cold IK
        solve (no current joints; raises :class:`s2r.core.errors.S2RError` if unreachable)."""
        p_world = self.mapping.sim_to_world_point(np.asarray(uv, dtype=float))
        return self.ik.solve(apply(self.T_base_world, p_world), None).q

    @staticmethod
    def send(robot: RobotLike, q_cmds: ArrayLike, dt: float, realtime: bool) -> None:
        """Send joint commands (n, 6), rad, over one control step of ``dt`` seconds, each for
        ``dt / n``. ``realtime``: the robot streams in the background and returns from
        ``servo_q`` at once (the real UR5e), so pace the commands in wall-clock time."""
        dt_wp = dt / len(q_cmds)
        t0 = time.perf_counter()
        for i, qc in enumerate(q_cmds):
            robot.servo_q(qc, dt_wp)
            if realtime:
                delay = t0 + (i + 1) * dt_wp - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
