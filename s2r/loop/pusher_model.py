"""Emulate the simulation's pusher dynamics on the real arm.

The policy was trained with a pusher that follows each target through the
simulation's PD law (SPEC section 3; :func:`policy.pushl.task.pd_velocity`): 10 substeps
of dt = 0.01 s with ``v += (k_p (a - p) - k_v v) dt``, ``p += v dt``. Sending the raw 10 Hz target to
the robot would give a different pusher path (the arm's own servo lag), so the
bridge integrates the same law here and streams the resulting 100 Hz waypoints
to the robot. Units: sim units and seconds (the caller maps waypoints to world).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from policy.pushl.task import CONTROL_HZ, PUSHER_KP, PUSHER_KV, SIM_HZ, pd_velocity


@dataclass
class PusherModelConfig:
    """PD constants of the simulated pusher (SPEC section 3; defaults: the task's)."""

    k_p: float = PUSHER_KP
    k_v: float = PUSHER_KV
    dt: float = 1.0 / SIM_HZ
    substeps: int = SIM_HZ // CONTROL_HZ
    #: Re-synchronise to the measured pusher when the emulated one is farther than this (sim units).
    resync_distance: float = 5.0


class PusherModel:
    """State (position, velocity) of the emulated pusher, in sim units."""

    def __init__(self, config: PusherModelConfig | None = None) -> None:
        self.config = config or PusherModelConfig()
        self.p: NDArray[np.float64] | None = None
        self.v = np.zeros(2)

    def reset(self, p: ArrayLike) -> None:
        """Start at the measured pusher position ``p`` (u, v), at rest."""
        self.p = np.asarray(p, dtype=float).reshape(2).copy()
        self.v = np.zeros(2)

    def sync(self, measured: ArrayLike) -> bool:
        """Snap to the measured pusher if it drifted more than ``resync_distance``; True if snapped."""
        m = np.asarray(measured, dtype=float).reshape(2)
        if self.p is None or float(np.linalg.norm(m - self.p)) > self.config.resync_distance:
            self.reset(m)
            return True
        return False

    def waypoints(self, target: ArrayLike) -> NDArray[np.float64]:
        """Advance one control step towards ``target`` (u, v); returns the (substeps, 2) positions
        at the end of each substep (the last one is the new state)."""
        if self.p is None:
            raise RuntimeError("PusherModel.reset() must be called first")
        c = self.config
        a = np.asarray(target, dtype=float).reshape(2)
        out = np.empty((c.substeps, 2))
        p, v = self.p, self.v
        for i in range(c.substeps):
            v = pd_velocity(p, v, a, c.k_p, c.k_v, c.dt)
            p = p + v * c.dt
            out[i] = p
        self.p, self.v = p, v
        return out
