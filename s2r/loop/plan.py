"""The policy's side of the loop: one pusher target per control step, from action chunks.

A policy returns one target (2,) or a chunk (k, 2) of targets (sim units); :class:`Planner`
asks for a new chunk only when the last one is used up. A policy that plans in the
simulation (``uses_env``, the scripted expert) gets a :class:`policy.pushl.env.PushLEnv`
set to the perceived state; the simulator is built on the first such plan only, so a
learned policy on the real table imports no physics engine.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from policy.pushl.policy import is_expert_spec, load_policy, uses_env
from s2r.core.errors import S2RError
from s2r.defaults import FIXTURES

#: The shipped policy checkpoint, the closed loop's default.
DEFAULT_POLICY = FIXTURES / "policy" / "ours.pt"


class Planner:
    """The policy's chunk queue. ``policy``: ``reset()``, ``act(obs, env)`` (:class:`policy.pushl.policy.Policy`)."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.queue: list[NDArray[np.float64]] = []
        self._env: Any = None

    def reset(self) -> None:
        """A new episode: reset the policy and drop the rest of its chunk."""
        self.policy.reset()
        self.queue = []

    def target(self, state: NDArray[np.float64], obs: NDArray[np.float64]) -> NDArray[np.float64]:
        """The pusher target (u, v), sim units, for this step: the next of the current chunk,
        or the first of a new one planned from ``obs`` (30,) (and ``state`` (8,) for a
        policy that plans in the simulation)."""
        if not self.queue:
            env = self._sim_at(state) if uses_env(self.policy) else None
            chunk = np.asarray(self.policy.act(obs, env), dtype=float).reshape(-1, 2)
            if len(chunk) == 0:
                raise S2RError("policy returned an empty action chunk")
            self.queue = list(chunk)
        return np.asarray(self.queue.pop(0), dtype=float)

    def _sim_at(self, state: NDArray[np.float64]) -> Any:
        if self._env is None:
            from policy.pushl.env import PushLEnv  # the simulator, only for policies that plan in it

            self._env = PushLEnv()
        self._env.set_state(state)
        return self._env


def resolve_policy(spec: str) -> Any:
    """``"expert"`` / ``"expert-legacy"`` or a checkpoint path -> a Push-L policy; a clear
    error when missing."""
    if not is_expert_spec(spec) and not Path(spec).is_file():
        hint = " (the shipped checkpoint; train one with `s2r policy train` or use --policy expert)" if Path(spec) == DEFAULT_POLICY else ""
        raise S2RError(f"policy checkpoint {spec} does not exist{hint}")
    return load_policy(spec)
