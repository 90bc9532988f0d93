"""The state expert with injected disturbances (DART-style): a rollout actor for
``s2r policy collect --actor perturbed-expert``.

A learned policy drifts off the demonstrated states and, measured in session 7, stalls
there: the pusher slows next to a block and its own near-zero velocity keeps it there.
The demonstrations never show those states, because the expert never stalls. This actor
drives with the expert but, every ``gap`` control steps, takes over for ``length`` steps
with a disturbance the learner makes itself:

* **hold**: the target stays where the pusher was when the disturbance began, so the
  pusher brakes to a stop (the stall);
* **offset**: the target jumps ``offset`` sim units away in a random direction (a wrong
  push), and stays there.

After a disturbance the expert plans again from the state (its buffered targets are
dropped), so the recovery it shows is a function of the state, as its labels are. The
labeller (:class:`policy.pushl.dagger.Labeller`) asks :meth:`PerturbedExpert.label_at`
which steps to label: the disturbed steps and the ``label_after`` steps after each, where
the states lie off the expert's own path; elsewhere a label would repeat a demonstration.

Each episode's disturbances depend only on its seed (:meth:`seed_episode`). Units: sim
units, control steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from policy.pushl.expert import AGENT_MAX, AGENT_MIN
from s2r.core.errors import ConfigError


@dataclass(frozen=True)
class PerturbConfig:
    """When and how :class:`PerturbedExpert` disturbs the expert (control steps, sim units).

    Attributes:
        gap: expert steps between disturbances, drawn uniformly from [lo, hi].
        length: steps a disturbance lasts, uniform in [lo, hi].
        hold_fraction: share of disturbances that hold the pusher (the rest are offsets).
        offset: distance of an offset target from the pusher, uniform in [lo, hi].
        label_after: steps after a disturbance's end that are still labelled.
    """

    gap: tuple[int, int] = (20, 50)
    length: tuple[int, int] = (3, 10)
    hold_fraction: float = 0.5
    offset: tuple[float, float] = (10.0, 40.0)
    label_after: int = 12

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the field that is out of range."""
        for name, lo_min in (("gap", 1), ("length", 1)):
            lo, hi = getattr(self, name)
            if int(lo) != lo or int(hi) != hi or not (lo_min <= lo <= hi):
                raise ConfigError(f"perturbation {name} = {lo},{hi}: expected integers {lo_min} <= lo <= hi")
        lo, hi = self.offset
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
            raise ConfigError(f"perturbation offset = {lo},{hi}: expected finite 0 <= lo <= hi (sim units)")
        if not (0.0 <= self.hold_fraction <= 1.0):
            raise ConfigError(f"perturbation hold fraction = {self.hold_fraction}: expected a value in [0, 1]")
        if int(self.label_after) != self.label_after or self.label_after < 0:
            raise ConfigError(f"perturbation label_after = {self.label_after}: expected an integer >= 0")


class PerturbedExpert:
    """Acts with ``expert`` and injects the disturbances of ``config`` (see the module doc).

    Implements :class:`policy.pushl.evaluate.Policy` (needs the env, as the expert does).
    """

    uses_env = True

    def __init__(self, expert: Any, config: PerturbConfig | None = None) -> None:
        self.expert = expert
        self.cfg = config or PerturbConfig()
        self.cfg.validate()
        self.seed_episode(0)

    def seed_episode(self, seed: int) -> None:
        """Re-seed the disturbances (call before each episode; the next :meth:`reset` uses it)."""
        self._seed = int(seed)

    def reset(self) -> None:
        self.expert.reset()
        self.rng = np.random.default_rng([self._seed, 0x5EED])
        self.t = 0
        self.next_start = self._draw_gap()
        self.end = -1  # exclusive end step of the current / last disturbance
        self.target: NDArray[np.float64] | None = None
        self.disturbed: list[tuple[int, int, str]] = []  # (start, end, kind) of each disturbance

    def _draw_gap(self) -> int:
        lo, hi = self.cfg.gap
        return int(self.rng.integers(lo, hi + 1))

    def label_at(self, t: int) -> bool:
        """Label step t? True from a disturbance's first step to ``label_after`` steps after its end."""
        for s, e, _ in self.disturbed:
            if s <= t < e + self.cfg.label_after:
                return True
        return False

    def act(self, obs: NDArray[np.float64], env: Any) -> NDArray[np.float64]:
        t = self.t
        self.t += 1
        if t == self.next_start:
            lo, hi = self.cfg.length
            n = int(self.rng.integers(lo, hi + 1))
            agent = np.asarray(env.agent_pos, dtype=float)
            if self.rng.random() < self.cfg.hold_fraction:
                kind, target = "hold", agent.copy()
            else:
                ang = float(self.rng.uniform(0.0, 2.0 * math.pi))
                dist = float(self.rng.uniform(*self.cfg.offset))
                target = agent + dist * np.array([math.cos(ang), math.sin(ang)])
                kind, target = "offset", np.clip(target, AGENT_MIN, AGENT_MAX)  # inside the arena
            self.target = target
            self.end = t + n
            self.disturbed.append((t, self.end, kind))
        if t < self.end and self.target is not None:
            return self.target.copy()
        if t == self.end:
            self.expert.reset()  # plan again from the state: no buffered targets from before
            self.next_start = t + self._draw_gap()
        return np.asarray(self.expert.act(obs, env), dtype=float)
