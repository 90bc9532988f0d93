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


#: The scripted experts: ``expert`` plans from the state alone
#: (:class:`policy.pushl.expert_state.StateExpert`), ``expert-legacy`` is the planner with
#: memory (:class:`policy.pushl.expert.ExpertPolicy`; its targets depend on the episode's past),
#: ``expert-smoothed`` executes the medoid of the state expert's plans from fixed nudges of
#: the state (:class:`policy.pushl.expert_smoothed.SmoothedExpert`, 9 plans per call).
EXPERTS = ("expert", "expert-legacy", "expert-smoothed")


class Replanned:
    """A policy run without memory: before every chunk it is reset and asked for ``every``
    targets from the current state (what a learned policy with T_a = ``every`` sees)."""

    uses_env = True

    def __init__(self, policy: Policy, every: int) -> None:
        if every < 1:
            raise S2RError(f"--replan-every must be >= 1, got {every}")
        self.policy, self.every = policy, int(every)

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs: NDArray[np.float64], env: PushLEnv) -> NDArray[np.float64]:
        self.policy.reset()
        return np.array([np.asarray(self.policy.act(obs, env), dtype=float).reshape(2) for _ in range(self.every)])


def parse_expert_spec(spec: str) -> tuple[str, dict[str, float | int]]:
    """``"NAME"`` or ``"NAME:FIELD=VALUE,FIELD=VALUE"`` -> (name in :data:`EXPERTS`, the
    config overrides). The fields are the numeric fields of the expert's config dataclass
    (:class:`policy.pushl.expert_state.StateExpertConfig`, or
    :class:`policy.pushl.expert_smoothed.SmoothedExpertConfig` for ``expert-smoothed``;
    the legacy planner takes none), each given once, finite, integral for int fields;
    ``replan_every`` has its own option. Raises :class:`S2RError` naming the bad part."""
    name, sep, rest = str(spec).partition(":")
    if name not in EXPERTS:
        raise S2RError(f"unknown expert {name!r} in {spec!r}: expected one of {', '.join(EXPERTS)}"
                       " (optionally followed by :FIELD=VALUE,...)")
    if not sep:
        return name, {}
    if name == "expert-legacy":
        raise S2RError(f"expert spec {spec!r}: the legacy planner takes no FIELD=VALUE options")
    import dataclasses
    import math

    from policy.pushl.expert_smoothed import SmoothedExpertConfig
    from policy.pushl.expert_state import StateExpertConfig

    fields = {f.name: str(f.type) for f in dataclasses.fields(
        StateExpertConfig if name == "expert" else SmoothedExpertConfig)}
    numeric = sorted(k for k, t in fields.items() if t in ("float", "int") and k != "replan_every")
    out: dict[str, float | int] = {}
    for item in rest.split(","):
        key, eq, text = (x.strip() for x in item.partition("="))
        if not eq or not key:
            raise S2RError(f"expert spec {spec!r}: {item!r} is not FIELD=VALUE")
        if key not in numeric:
            raise S2RError(f"expert spec {spec!r}: {key!r} is not a numeric field of {name}'s config; "
                           f"expected one of {', '.join(numeric)}")
        if key in out:
            raise S2RError(f"expert spec {spec!r}: {key} given twice")
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not math.isfinite(v) or (fields[key] == "int" and v != int(v)):
            want = "an integer" if fields[key] == "int" else "a finite number"
            raise S2RError(f"expert spec {spec!r}: {key}={text!r}: expected {want}")
        out[key] = int(v) if fields[key] == "int" else v
    return name, out


def load_expert(spec: str = "expert", replan_every: int | None = None) -> Policy:
    """A scripted expert from a spec (:func:`parse_expert_spec`: a name of :data:`EXPERTS`,
    optionally with config overrides, e.g. ``"expert:place_slack=2"``). ``replan_every``:
    re-plan from the state after this many targets with no memory (the state expert's own
    ``replan_every``; the legacy planner is wrapped in :class:`Replanned`); None keeps each
    expert's default (the state expert re-plans after ``StateExpertConfig.replan_every`` = 4
    targets; the legacy planner keeps its memory)."""
    name, overrides = parse_expert_spec(spec)
    if name in ("expert", "expert-smoothed"):
        import dataclasses

        from policy.pushl.expert_smoothed import SmoothedExpert, SmoothedExpertConfig
        from policy.pushl.expert_state import StateExpert, StateExpertConfig

        cfg = StateExpertConfig() if name == "expert" else SmoothedExpertConfig()
        if replan_every is not None:
            if replan_every < 1:
                raise S2RError(f"--replan-every must be >= 1, got {replan_every}")
            cfg = dataclasses.replace(cfg, replan_every=int(replan_every))
        cfg = dataclasses.replace(cfg, **overrides)
        try:
            return StateExpert(cfg) if name == "expert" else SmoothedExpert(cfg)
        except ValueError as exc:
            raise S2RError(f"expert spec {spec!r}: {exc}") from exc
    from policy.pushl.expert import ExpertPolicy

    return ExpertPolicy() if replan_every is None else Replanned(ExpertPolicy(), replan_every)


def expert_config(spec: str = "expert", replan_every: int | None = None) -> dict[str, Any]:
    """The config (as a dict) of the expert that :func:`load_expert` builds from these
    arguments, overrides included: what a file written with that expert records."""
    from dataclasses import asdict

    ex = load_expert(spec, replan_every)
    return asdict(getattr(ex, "policy", ex).cfg)


def is_expert_spec(spec: str) -> bool:
    """Does ``spec`` name a scripted expert (with or without ``:FIELD=VALUE`` options)?"""
    return str(spec).partition(":")[0] in EXPERTS


def load_policy(spec: str, replan_every: int | None = None, diffusion: dict[str, Any] | None = None) -> Policy:
    """A policy from a spec string.

    ``"expert"`` / ``"expert-legacy"`` / ``"expert-smoothed"`` -> a scripted expert (:func:`load_expert`, with
    ``replan_every``); a path to a ``.pt`` checkpoint ->
    ``policy.diffusion.load_policy_from_checkpoint(path)`` (``replan_every`` must be None:
    a checkpoint re-plans every T_a steps). ``diffusion``: sampling overrides of a checkpoint
    (:func:`policy.diffusion.config.with_sampling` keywords, e.g. ``{"candidates": 8,
    "temperature": 1.0}``; validated, :class:`ConfigError` names the bad field); an expert
    takes none.
    """
    if is_expert_spec(spec):
        if diffusion:
            raise S2RError(f"sampling settings ({', '.join(sorted(diffusion))}) apply to a .pt checkpoint, "
                           f"not to the scripted expert {spec!r}")
        return load_expert(spec, replan_every)
    if replan_every is not None:
        raise S2RError(f"--replan-every applies to the scripted experts ({', '.join(EXPERTS)}), "
                       f"not to {spec!r}; a checkpoint re-plans every T_a steps (`s2r policy eval --action-steps`)")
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
        return load_policy_from_checkpoint(str(path), diffusion=dict(diffusion) if diffusion else None)
    raise S2RError(f"unknown policy {spec!r}: expected one of {', '.join(EXPERTS)} or a path to a .pt checkpoint")
