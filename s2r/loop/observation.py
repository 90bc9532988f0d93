"""The bridge's first half: perceived world poses -> the policy's sim-frame state.

:class:`Observer` maps each block's world pose (x, y, yaw; metres, radians) to the sim
plane (u, v, theta; sim units, radians) with the rig's :class:`SimMapping`, holds a lost
block at its last pose (counting the lost steps), adds the pusher from the robot's joints
(never from vision) and builds the (30,) observation. Given the true sim state
(synthetic table), it also accumulates the perception errors.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from policy.pushl.task import STATE_DIM, observation_from_state
from transforms.blocks import BLOCK_NAMES
from transforms.sim_mapping import SimMapping, wrap_angle


class Observer:
    """World block estimates + pusher (sim) -> the state vector (8,) and observation (30,).

    Args:
        mapping: the rig's sim <-> world mapping.
        max_lost_steps: a block may be lost this many consecutive steps (its last pose is
            held); one more ends the episode (:meth:`update` returns a status).
    """

    def __init__(self, mapping: SimMapping, max_lost_steps: int = 10) -> None:
        self.mapping = mapping
        self.max_lost_steps = max_lost_steps
        self.reset()

    def reset(self) -> None:
        """Forget the held poses, the lost counters and the accumulated errors (a new episode)."""
        self.last_pose: dict[str, NDArray[np.float64]] = {}
        self.lost_run = {b: 0 for b in BLOCK_NAMES}
        #: Steps each block was lost in this episode.
        self.lost_total = {b: 0 for b in BLOCK_NAMES}
        self.err_mm: list[float] = []
        self.err_deg: list[float] = []

    def update(
        self, estimates: Mapping[str, Any], pusher_uv: ArrayLike, truth: ArrayLike | None = None
    ) -> tuple[NDArray[np.float64], dict[str, bool], str]:
        """One step's state from the estimates (``{block: obj with .found, .pose2d}``, world)
        and the pusher tip ``pusher_uv`` (sim units, from FK).

        Returns ``(state, found, status)``: the state (8,) in sim units; which blocks were
        found this step; ``status`` "" to go on, or why the episode must end (a block never
        seen yet, or lost longer than ``max_lost_steps``). ``truth`` (8,), the true sim
        state at capture time, adds this step's errors of the found blocks.
        """
        state = np.zeros(STATE_DIM)
        found: dict[str, bool] = {}
        for k, b in enumerate(BLOCK_NAMES):
            e = estimates.get(b)
            ok = e is not None and bool(e.found)
            found[b] = ok
            if ok:
                self.last_pose[b] = self.mapping.world_to_sim_pose2d(e.pose2d)
                self.lost_run[b] = 0
            else:
                self.lost_run[b] += 1
                self.lost_total[b] += 1
            if b not in self.last_pose:
                return state, found, f"block {b} not found in the first frame"
            state[3 * k : 3 * k + 3] = self.last_pose[b]
        lost = [b for b, n in self.lost_run.items() if n > self.max_lost_steps]
        if lost:
            return state, found, "blocks lost: " + ", ".join(lost)
        state[6:8] = pusher_uv
        if truth is not None:
            self._add_errors(state, found, np.asarray(truth, dtype=float))
        return state, found, ""

    @staticmethod
    def observation(state: ArrayLike) -> NDArray[np.float64]:
        """The policy's (30,) observation of a state (8,) (:func:`policy.pushl.task.observation_from_state`)."""
        return observation_from_state(state)

    def _add_errors(self, state: NDArray[np.float64], found: dict[str, bool], truth: NDArray[np.float64]) -> None:
        for k, b in enumerate(BLOCK_NAMES):
            if found[b]:
                d = state[3 * k : 3 * k + 2] - truth[3 * k : 3 * k + 2]
                self.err_mm.append(float(np.linalg.norm(d)) * self.mapping.scale * 1e3)
                self.err_deg.append(abs(math.degrees(wrap_angle(state[3 * k + 2] - truth[3 * k + 2]))))

    def perception_error(self) -> dict[str, float]:
        """Median and p95 of the accumulated errors (mm in world, degrees); {} without truth."""
        return _error_summary(self.err_mm, self.err_deg)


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
