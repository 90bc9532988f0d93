"""How fast a Push-L episode closes in on the goal.

The goal distance (:func:`policy.pushl.goal_distance.goal_distance`: the mean keypoint
distance to the nearer goal tiling, sim units) is read at every step of an episode's
observations. An episode's pace is:

- ``first_below``: for each threshold (sim units), the first step at which the goal distance
  is below it (None if never);
- its ``chunk``-step intervals (the policy's action chunk, T_a = 4) classified as ``static``
  (the goal distance changes by at most ``static_units``), ``better`` or ``worse``, as
  fractions of the intervals;
- ``gained`` / ``lost``: the goal distance won in the better intervals and given back in the
  worse ones (sim units);
- ``pusher_step``: the median distance the pusher travels per control step (sim units).

Two policies compared on the same seeds (``benchmarks/policy_pace.py``) show where one loses
time against the other: in the approach (the higher thresholds) or in the insertion (the
lower), by standing still or by undoing progress.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

from policy.pushl.goal_distance import goal_distance
from policy.pushl.task import OBS_DIM


@dataclass(frozen=True)
class PaceConfig:
    """What :func:`episode_pace` measures.

    Attributes:
        thresholds: goal distances (sim units, > 0) whose first crossing is reported.
        chunk: interval length (control steps, >= 1) of the static / better / worse counts.
        static_units: an interval whose goal distance changes by at most this (sim units,
            >= 0) is static.
    """

    thresholds: tuple[float, ...] = (80.0, 60.0, 40.0, 20.0, 10.0)
    chunk: int = 4
    static_units: float = 0.3

    def __post_init__(self) -> None:
        th = tuple(float(t) for t in self.thresholds)
        if not th or not all(np.isfinite(t) and t > 0 for t in th):
            raise ValueError(f"thresholds {self.thresholds!r}: expected one or more finite distances > 0 (sim units)")
        if int(self.chunk) != self.chunk or self.chunk < 1:
            raise ValueError(f"chunk {self.chunk!r}: expected an integer >= 1 (control steps)")
        if not (np.isfinite(self.static_units) and self.static_units >= 0):
            raise ValueError(f"static_units {self.static_units!r}: expected a finite distance >= 0 (sim units)")
        object.__setattr__(self, "thresholds", th)


def episode_pace(observations: ArrayLike, cfg: PaceConfig | None = None) -> dict[str, Any]:
    """Observations (T + 1, 30) of one episode (sim units; the first after reset) -> its pace
    (see the module doc): ``first_below`` {threshold: step or None}, ``static`` / ``better`` /
    ``worse`` (fractions of the ``chunk``-step intervals; 0 where the episode is shorter than
    one), ``gained`` / ``lost`` (sim units), ``pusher_step`` (sim units; 0 for one observation)
    and ``steps`` (T)."""
    cfg = cfg or PaceConfig()
    obs = np.asarray(observations, dtype=float)
    if obs.ndim != 2 or obs.shape[1] != OBS_DIM or len(obs) < 1:
        raise ValueError(f"observations of shape {obs.shape}: expected (T + 1, {OBS_DIM}) with T >= 0")
    gd = goal_distance(obs[:, : OBS_DIM - 2])
    first = {}
    for th in cfg.thresholds:
        below = np.flatnonzero(gd < th)
        first[th] = int(below[0]) if len(below) else None
    n = (len(gd) - 1) // cfg.chunk
    d = gd[cfg.chunk * np.arange(1, n + 1)] - gd[cfg.chunk * np.arange(n)]
    frac = (lambda m: float(np.mean(m))) if n else (lambda m: 0.0)
    steps = np.hypot(*np.diff(obs[:, OBS_DIM - 2 :], axis=0).T) if len(obs) > 1 else np.zeros(1)
    return {
        "steps": len(gd) - 1,
        "first_below": first,
        "static": frac(np.abs(d) <= cfg.static_units),
        "better": frac(d < -cfg.static_units),
        "worse": frac(d > cfg.static_units),
        "gained": float(-d[d < -cfg.static_units].sum()),
        "lost": float(d[d > cfg.static_units].sum()),
        "pusher_step": float(np.median(steps)),
    }


def summarize_pace(paces: Sequence[dict[str, Any]], cfg: PaceConfig | None = None) -> dict[str, Any]:
    """Episode paces (:func:`episode_pace`, same ``cfg``) -> ``first_below`` {threshold:
    {"reached": count, "median_step": median over the episodes that reached it, or None}} and
    the means over episodes of ``static``, ``better``, ``worse``, ``gained``, ``lost`` and
    ``pusher_step``."""
    cfg = cfg or PaceConfig()
    if not paces:
        raise ValueError("summarize_pace: no episodes")
    out: dict[str, Any] = {"first_below": {}}
    for th in cfg.thresholds:
        steps = [p["first_below"][th] for p in paces if p["first_below"][th] is not None]
        out["first_below"][th] = {"reached": len(steps), "median_step": float(np.median(steps)) if steps else None}
    for key in ("static", "better", "worse", "gained", "lost", "pusher_step"):
        out[key] = float(np.mean([p[key] for p in paces]))
    return out
