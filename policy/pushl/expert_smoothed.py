"""A smoothed state expert: the medoid of the state expert's plans from nudged copies of the state.

:class:`policy.pushl.expert_state.StateExpert` is a function of the state, but not a
smooth one: its plan is the argmax over candidate pushes and phases with hard thresholds,
and a nudge of 1 sim unit changes the largest of its first 4 targets by more than 20 units
at about half of the demonstrations' plan-start states
(``benchmarks/expert_sensitivity.md``). A learner that interpolates between demonstrated
states cannot imitate a teacher that fragmented.

:class:`SmoothedExpert` plans from the state and from ``samples`` copies of it moved by
fixed offsets (drawn once from ``smooth_seed``: the same offsets at every state, so nearby states
see shifted copies of the same neighbourhood and the result stays a function of the state),
then executes the **medoid** plan: the one whose first ``horizon`` targets are closest, in
summed distance, to the others' (ties: the unmoved state's plan, then the lower offset
index). It is a plan the state expert really makes, so it is physically meaningful; it
changes only where most of the neighbourhood changes its mind, not at every thin sliver
of a decision boundary. Cost: ``samples + 1`` plans per planning call.

Offsets: each block's position and the pusher's by N(0, eps^2) per axis (sim units), each
block's angle by N(0, (eps / :data:`ANGLE_ARM`)^2) rad (the turn that moves a point
:data:`ANGLE_ARM` units from the block's origin by eps); velocities unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from policy.pushl.env import PushLEnv
from policy.pushl.expert_state import StateExpert, StateExpertConfig

#: lever arm (sim units) that turns a position nudge eps into an angle nudge eps / ANGLE_ARM (rad)
ANGLE_ARM = 50.0

#: indices of a :meth:`PushLEnv.save` snapshot that a nudge moves: (u, v, theta) of each
#: block, then the pusher's (u, v)
_NUDGED = (0, 1, 2, 6, 7, 8, 12, 13)


def nudge_offsets(eps: float, rng: np.random.Generator, count: int = 1) -> NDArray[np.float64]:
    """(count, 8) offsets for :func:`nudge_snapshot`: block positions and the pusher by
    N(0, eps^2) per axis (sim units), block angles by N(0, (eps / ANGLE_ARM)^2) (rad).
    The draws are made in the order u0, v0, th0, u1, v1, th1, pusher u, v per offset."""
    if not (math.isfinite(eps) and eps >= 0):
        raise ValueError(f"nudge size eps must be finite and >= 0 (sim units), got {eps}")
    z = rng.normal(size=(int(count), 8)) * eps
    z[:, [2, 5]] /= ANGLE_ARM
    return z


def nudge_snapshot(snap: tuple, offset: NDArray[np.float64]) -> tuple:
    """``snap`` (a :meth:`PushLEnv.save` snapshot) with ``offset`` (8,) added to the block
    poses and the pusher position; velocities unchanged. A zero offset returns equal values."""
    s = list(snap)
    for i, d in zip(_NUDGED, np.asarray(offset, dtype=float).reshape(8)):
        s[i] += float(d)
    return tuple(s)


@dataclass(frozen=True)
class SmoothedExpertConfig(StateExpertConfig):
    """:class:`StateExpertConfig` plus the smoothing (sim units)."""

    samples: int = 8  # nudged copies planned besides the state itself
    smooth_eps: float = 1.0  # nudge size (sim units; angles eps / ANGLE_ARM rad)
    horizon: int = 4  # targets compared by the medoid (T_a of the shipped policies)
    smooth_seed: int = 0  # seed of the fixed offsets


def medoid_index(plans: list[NDArray[np.float64]], horizon: int) -> int:
    """Index of the plan whose first ``horizon`` targets (a shorter plan is padded with
    its last target) have the smallest summed mean distance to the other plans'; ties go
    to the lowest index. Sim units."""
    if not plans:
        raise ValueError("medoid of no plans")
    P = np.stack([np.concatenate([p[:horizon], np.repeat(p[-1:], max(0, horizon - len(p)), axis=0)])
                  for p in (np.asarray(q, dtype=float).reshape(-1, 2) for q in plans)])
    D = np.linalg.norm(P[:, None] - P[None], axis=-1).mean(axis=-1)  # (n, n) mean target distance
    return int(np.argmin(D.sum(axis=1)))  # argmin keeps the first of equal sums


class SmoothedExpert(StateExpert):
    """The medoid of :class:`StateExpert` plans from fixed nudges of the state (module doc).

    Implements :class:`policy.pushl.evaluate.Policy`; ``plan_from(env)`` is a function of
    ``env``'s state (``env`` is not stepped); ``act`` buffers ``replan_every`` targets.
    """

    def __init__(self, config: SmoothedExpertConfig | None = None) -> None:
        cfg = config or SmoothedExpertConfig()
        if cfg.samples < 0 or cfg.horizon < 1:
            raise ValueError(f"samples must be >= 0 and horizon >= 1, got {cfg.samples}, {cfg.horizon}")
        super().__init__(cfg)
        self.cfg: SmoothedExpertConfig
        rng = np.random.default_rng(cfg.smooth_seed)
        self.offsets = np.concatenate([np.zeros((1, 8)), nudge_offsets(cfg.smooth_eps, rng, cfg.samples)])
        self._scratch = PushLEnv()
        #: index into :attr:`offsets` of the last plan chosen (0: the unmoved state)
        self.chosen = 0

    def plan_from(self, env: PushLEnv) -> list[NDArray[np.float64]]:
        """Targets (sim units): the medoid of the plans from the state of ``env`` and its
        nudged copies."""
        snap = env.save()
        plans, logs = [], []
        for k, off in enumerate(self.offsets):
            if k == 0:
                src = env
            else:
                self._scratch.restore(nudge_snapshot(snap, off), fresh=True)
                src = self._scratch
            n0 = len(self.log) if self.debug else 0
            plans.append(super().plan_from(src))
            if self.debug:
                logs.append(self.log[n0:])
                del self.log[n0:]
        self.chosen = medoid_index([np.asarray(p, dtype=float) for p in plans], self.cfg.horizon)
        if self.debug:
            self.log.extend(logs[self.chosen])
        return plans[self.chosen]
