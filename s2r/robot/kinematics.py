"""UR5e forward kinematics with Pinocchio on the generated URDF (:mod:`s2r.robot.urdf`).

All poses are in the controller ``base`` frame (SPEC section 1), metres. Frames:
``tool0`` (flange) and ``pusher`` (pusher tip, ``tcp_offset_m`` along tool z).
:func:`s2r.robot.dh.dh_fk` is the independent numpy reference.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.defaults import TCP_OFFSET_M
from s2r.core.errors import S2RError
from s2r.robot.dh import Q_LOWER, Q_UPPER
from s2r.robot.urdf import default_urdf_path, ur5e_urdf


class UR5eKinematics:
    """A Pinocchio model + data of the UR5e with a pusher (not thread-safe: one per thread).

    ``tcp_offset_m`` is ``T_tool0_pusher``'s z offset (m); the default uses the
    fixture file ``fixtures/ur5e_s2r.urdf``.
    """

    def __init__(self, tcp_offset_m: float = TCP_OFFSET_M) -> None:
        import pinocchio as pin

        self.pin = pin
        self.tcp_offset_m = float(tcp_offset_m)
        if math.isclose(self.tcp_offset_m, TCP_OFFSET_M):
            self.model = pin.buildModelFromUrdf(str(default_urdf_path()))
        else:
            self.model = pin.buildModelFromXML(ur5e_urdf(self.tcp_offset_m))
        self.data = self.model.createData()
        self.tool0_id = self.model.getFrameId("tool0")
        self.pusher_id = self.model.getFrameId("pusher")
        self.q_lower = Q_LOWER.copy()
        self.q_upper = Q_UPPER.copy()

    def _q(self, q: ArrayLike) -> NDArray[np.float64]:
        qv = np.asarray(q, dtype=float).reshape(-1)
        if qv.shape != (6,) or not math.isfinite(sum(qv.tolist())):
            raise S2RError(f"joint vector must be 6 finite angles (rad), got {np.asarray(q).tolist()}")
        return qv

    def frame_pose(self, q: ArrayLike, frame_id: int) -> NDArray[np.float64]:
        """``T_base_<frame>`` (4x4) at joint angles ``q`` (rad)."""
        pin = self.pin
        qv = self._q(q)
        pin.forwardKinematics(self.model, self.data, qv)
        M = pin.updateFramePlacement(self.model, self.data, frame_id)
        return np.asarray(M.homogeneous).copy()

    def fk(self, q: ArrayLike) -> NDArray[np.float64]:
        """``T_base_tool0`` (4x4, m) at ``q`` (6, rad)."""
        return self.frame_pose(q, self.tool0_id)

    def pusher_fk(self, q: ArrayLike) -> NDArray[np.float64]:
        """``T_base_pusher`` (4x4, m): the pusher tip frame at ``q`` (6, rad)."""
        return self.frame_pose(q, self.pusher_id)

    def pusher_jacobian(self, q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(``T_base_pusher``, 6x6 Jacobian [v; omega] of the pusher frame in base axes)."""
        pin = self.pin
        J = pin.computeFrameJacobian(self.model, self.data, self._q(q), self.pusher_id, pin.LOCAL_WORLD_ALIGNED)
        return np.asarray(self.data.oMf[self.pusher_id].homogeneous), J


@functools.lru_cache(maxsize=8)
def get_kinematics(tcp_offset_m: float = TCP_OFFSET_M) -> UR5eKinematics:
    """A shared :class:`UR5eKinematics` per TCP offset (built once)."""
    return UR5eKinematics(tcp_offset_m)


def fk(q: ArrayLike, tcp_offset_m: float = TCP_OFFSET_M) -> NDArray[np.float64]:
    """``T_base_tool0`` (4x4, metres, controller base frame) at joint angles ``q`` (6, rad)."""
    return get_kinematics(tcp_offset_m).fk(q)


def pusher_fk(q: ArrayLike, tcp_offset_m: float = TCP_OFFSET_M) -> NDArray[np.float64]:
    """``T_base_pusher`` (4x4, m): the pusher tip, ``tcp_offset_m`` along tool0 z, at ``q`` (rad)."""
    return get_kinematics(tcp_offset_m).pusher_fk(q)
