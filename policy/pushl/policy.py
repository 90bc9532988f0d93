"""The Push-L policy interface and the loader of the shipped policies, without the simulator.

Policies plug in through :class:`Policy`: ``reset()`` once per episode, ``act(obs, env)``
returns one target (2,) or a chunk (k, 2) of targets, sim units, executed in order.
``env`` is a :class:`policy.pushl.env.PushLEnv` set to the current state, for policies
that plan in the simulation (the scripted expert); a policy whose ``uses_env`` attribute
is False (the diffusion policy) gets ``None`` from the closed loop, which then never
builds a simulator (:class:`s2r.loop.runner.ClosedLoop`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.core.errors import S2RError

if TYPE_CHECKING:
    from policy.pushl.env import PushLEnv


@runtime_checkable
class Policy(Protocol):
    """A Push-L controller.

    ``reset()`` is called at the start of every episode. ``act(obs, env)``
    gets the (30,) observation and the env (read-only use: a policy must not
    step it) and returns the pusher target (u, v) in sim units, or a chunk
    (k, 2) of targets executed one per control step.
    """

    def reset(self) -> None: ...

    def act(self, obs: NDArray[np.float64], env: PushLEnv) -> ArrayLike: ...


def uses_env(policy: Any) -> bool:
    """Does ``policy.act`` need the simulator env? (its ``uses_env`` attribute, default True)."""
    return bool(getattr(policy, "uses_env", True))


def load_policy(spec: str) -> Policy:
    """A policy from a spec string.

    ``"expert"`` -> the scripted expert (:class:`policy.pushl.expert.ExpertPolicy`);
    a path to a ``.pt`` checkpoint -> ``policy.diffusion.load_policy_from_checkpoint(path)``.
    """
    if spec == "expert":
        from policy.pushl.expert import ExpertPolicy

        return ExpertPolicy()
    path = Path(spec)
    if path.suffix == ".pt":
        if not path.is_file():
            raise S2RError(f"policy checkpoint {path} does not exist")
        try:
            from policy.diffusion import load_policy_from_checkpoint  # type: ignore[attr-defined]
        except ImportError as exc:
            raise S2RError(
                f"cannot load checkpoint {path}: policy.diffusion.load_policy_from_checkpoint "
                f"is not available ({exc})"
            ) from exc
        return load_policy_from_checkpoint(str(path))
    raise S2RError(f"unknown policy {spec!r}: expected 'expert' or a path to a .pt checkpoint")
