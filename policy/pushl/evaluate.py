"""Evaluate Push-L policies with the seed's protocol (SPEC section 3).

Protocol: episodes from seeds (default 100000..100049) or from explicit initial
states, at most ``max_steps`` control steps, stop early on success; success
rate = fraction of episodes that end in success; score = mean over episodes of
the maximum reward.

Policies plug in through :class:`policy.pushl.policy.Policy` (``reset()`` once per
episode, ``act(obs, env)`` returns one target (2,) or a chunk (k, 2) of targets, sim
units, executed in order) and :func:`policy.pushl.policy.load_policy`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from policy.pushl.env import PushLEnv
from policy.pushl.policy import Policy, load_policy  # noqa: F401  (re-exported: the CLI and tests load from here)
from policy.pushl.task import ARENA_HI, ARENA_LO, STATE_DIM, summarize_episodes
from s2r.core import interrupts
from s2r.core.errors import S2RError

#: The seed's test seeds.
TEST_SEEDS: tuple[int, ...] = tuple(range(100000, 100050))
DEFAULT_MAX_STEPS = 500
#: :attr:`EpisodeResult.stalled`: the last this many steps of a failed episode, and the most
#: (sim units) that any block's position may spread over them for the episode to count as stalled.
STALL_STEPS, STALL_SPREAD = 100, 1.0


def refuse_test_seeds(seeds, use: str, instead: str) -> list[int]:
    """``seeds`` as a list of ints, or :class:`S2RError` naming the test seeds among them
    (:data:`TEST_SEEDS` are for the final evaluation only). ``use``: what the seeds were
    meant for (e.g. "training data"); ``instead``: the seeds to suggest."""
    out = [int(s) for s in seeds]
    if not out:
        raise S2RError("--seeds: no seeds given")
    bad = sorted(set(out) & set(TEST_SEEDS))
    if bad:
        shown = f"{bad[0]}-{bad[-1]}" if len(bad) > 1 else str(bad[0])
        raise S2RError(f"--seeds includes {len(bad)} test seed(s) ({shown}): seeds {TEST_SEEDS[0]}-{TEST_SEEDS[-1]} "
                       f"are for the final evaluation only, never for {use}; use {instead}")
    return out


@dataclass
class EpisodeResult:
    """One episode. ``states`` (T+1, 8) starts with the settled initial state;
    ``actions`` (T, 2) are the targets sent; ``rewards`` (T,)."""

    seed: int | None
    init_state: NDArray[np.float64]
    success: bool
    steps: int
    max_reward: float
    final_coverage: float
    states: NDArray[np.float64] = field(repr=False)
    observations: NDArray[np.float64] = field(repr=False)
    actions: NDArray[np.float64] = field(repr=False)
    rewards: NDArray[np.float64] = field(repr=False)

    @property
    def block_left_arena(self) -> bool:
        """True if a block's centre of gravity crossed a wall's centre line at any step.

        The kinematic pusher is not stopped by the walls, so a block pressed against a wall
        can be squeezed through it (seed physics); such a block cannot come back."""
        return bool(left_arena(self.observations).any())

    @property
    def stalled(self) -> bool:
        """True if the episode failed with the blocks static at its end: over the last
        :data:`STALL_STEPS` steps no block's position (u or v) spread by :data:`STALL_SPREAD`
        sim units or more. A memoryless deterministic policy that revisits a state repeats
        itself: its episode ends in a fixed point or a limit cycle of the pusher (session 17:
        25 of the block-frame lookup's 45 failures on seeds 5000-5049)."""
        if self.success or len(self.states) <= STALL_STEPS:
            return False
        tail = np.asarray(self.states, dtype=float)[-STALL_STEPS:, [0, 1, 3, 4]]
        return bool(np.ptp(tail, axis=0).max() < STALL_SPREAD)

    def summary(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "init_state": self.init_state.tolist(),
            "success": self.success,
            "steps": self.steps,
            "max_reward": self.max_reward,
            "final_coverage": self.final_coverage,
            "block_left_arena": self.block_left_arena,
            "stalled": self.stalled,
        }


def left_arena(observations: ArrayLike) -> NDArray[np.bool_]:
    """Per observation (..., 30): does a block's centre of gravity (its keypoint 6) lie
    outside the walls' centre lines (u or v outside [5, 506], sim units)?"""
    from transforms.blocks import NUM_KEYPOINTS

    obs = np.asarray(observations, dtype=float)
    k = 2 * (NUM_KEYPOINTS - 1)
    cogs = np.stack([obs[..., k : k + 2], obs[..., 2 * NUM_KEYPOINTS + k : 2 * NUM_KEYPOINTS + k + 2]], axis=-2)
    return ((cogs < ARENA_LO) | (cogs > ARENA_HI)).any(axis=(-1, -2))


def run_episode(
    policy: Policy,
    env: PushLEnv | None = None,
    seed: int | None = None,
    init_state: ArrayLike | None = None,
    max_steps: int = DEFAULT_MAX_STEPS,
    frames: list | None = None,
    render_size: int = 256,
) -> EpisodeResult:
    """Run one episode from ``seed`` or ``init_state``; stop on success or after ``max_steps``.

    If ``frames`` is a list, an RGB frame is appended after reset and after every step.
    """
    env = env or PushLEnv()
    _, info = env.reset(seed=seed, state=init_state)
    policy.reset()
    return continue_episode(policy, env, max_steps=max_steps, frames=frames, render_size=render_size,
                            init_state=info["init_state"])


def continue_episode(
    policy: Policy,
    env: PushLEnv,
    max_steps: int = DEFAULT_MAX_STEPS,
    frames: list | None = None,
    render_size: int = 256,
    init_state: ArrayLike | None = None,
) -> EpisodeResult:
    """Let ``policy`` act from ``env``'s current state (a reset, or a state reached by other
    actions: a takeover) for at most ``max_steps`` more steps; stop on success.

    The policy is not reset here (:func:`run_episode` does; a takeover may have primed its
    history). The result's first state is ``env``'s state now; its ``init_state`` is
    ``init_state`` if given (:func:`run_episode` passes the state before settling, which
    :meth:`PushLEnv.replayed` expects), else that first state. ``steps`` counts this call's
    steps, and ``seed`` is ``env.seed``.
    """
    info = env._info()
    obs = env.observation()
    init = np.asarray(env.get_state() if init_state is None else init_state, dtype=float).reshape(STATE_DIM)
    states, observations, actions, rewards = [info["state"]], [obs], [], []
    max_reward, success, cov = info["reward"], info["success"], info["coverage"]
    if frames is not None:
        frames.append(env.render(render_size))
    while not success and len(actions) < max_steps:
        chunk = np.asarray(policy.act(obs, env), dtype=float)
        chunk = chunk.reshape(-1, 2)
        if len(chunk) == 0:
            raise S2RError("policy returned an empty action chunk")
        for a in chunk:
            obs, reward, success, _, info = env.step(a)
            actions.append(a.copy())
            rewards.append(reward)
            states.append(info["state"])
            observations.append(obs)
            max_reward, cov = max(max_reward, reward), info["coverage"]
            if frames is not None:
                frames.append(env.render(render_size, action=a))
            if success or len(actions) >= max_steps:
                break
    return EpisodeResult(
        seed=env.seed,
        init_state=init,
        success=bool(success),
        steps=len(actions),
        max_reward=float(max_reward),
        final_coverage=float(cov),
        states=np.array(states),
        observations=np.array(observations),
        actions=np.array(actions).reshape(-1, 2),
        rewards=np.array(rewards),
    )


def parse_seed_range(text: str) -> list[int]:
    """``"A-B"`` (inclusive) or ``"A,B,C"`` -> list of seeds (:func:`s2r.core.seeds.parse_seeds`)."""
    from s2r.core.seeds import SEED_MAX, parse_seeds

    try:
        return parse_seeds(text)
    except ValueError:
        raise S2RError(
            f"--seeds {text!r}: expected A-B (inclusive, A <= B) or a non-empty comma list of seeds in [0, {SEED_MAX}]"
        ) from None


def load_init_states(path: str | os.PathLike) -> list[NDArray[np.float64]]:
    """Read a JSON list of ``[u0, v0, theta0, u1, v1, theta1, agent_u, agent_v]``, or of
    named entries ``{"name": ..., "state": [...]}`` (see :func:`load_named_init_states`)."""
    return [s for _, s in load_named_init_states(path)]


def load_named_init_states(path: str | os.PathLike) -> list[tuple[str, NDArray[np.float64]]]:
    """``(name, state)`` pairs from a JSON list of states or of ``{"name", "state"}`` entries;
    plain states are named ``"<file>[i]"``."""
    from s2r.core.json_file import load_json

    p = Path(path)
    data = load_json(p, "--init-states")
    out = []
    if not isinstance(data, list) or not data:
        raise S2RError(f"--init-states {p}: expected a non-empty JSON list of 8-number lists"
                       + (" (the list is empty)" if data == [] else ""))
    for i, s in enumerate(data):
        name = f"{p.name}[{i}]"
        if isinstance(s, dict):
            name = str(s.get("name", name))
            s = s.get("state")
        try:
            arr = np.asarray(s, dtype=float) if isinstance(s, list) else None
        except (TypeError, ValueError):  # strings, ragged lists
            arr = None
        if arr is None or arr.shape != (STATE_DIM,) or not np.all(np.isfinite(arr)):
            raise S2RError(
                f"--init-states {p}: entry {i} must be [u0, v0, theta0, u1, v1, theta1, agent_u, agent_v]"
                " or {\"name\": ..., \"state\": [...]}"
            )
        out.append((name, arr))
    return out


def evaluate_policy(
    policy: Policy,
    seeds: Iterable[int] | None = None,
    init_states: Sequence[ArrayLike] | None = None,
    max_steps: int = DEFAULT_MAX_STEPS,
    progress: bool = False,
    on_episode: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Evaluate ``policy`` on seeds (default :data:`TEST_SEEDS`) or on explicit initial states.
    ``on_episode``, if given, is called with each episode's :meth:`EpisodeResult.summary` as it
    ends (e.g. to report progress from a worker process).

    Returns the statistics of :func:`policy.pushl.task.summarize_episodes` (``episodes``,
    ``successes``, ``success_rate``, ``mean_score``, ``mean_steps``, ``mean_steps_success``),
    ``max_steps``, ``episodes_block_left_arena`` (episodes in which a block was squeezed through a wall:
    see :attr:`EpisodeResult.block_left_arena`), ``episodes_stalled`` (failed episodes that ended with the
    blocks static: :attr:`EpisodeResult.stalled`) and ``per_episode`` (list of :meth:`EpisodeResult.summary`).
    """
    env = PushLEnv()
    jobs: list[tuple[int | None, Any]]
    if init_states is not None:
        jobs = [(None, s) for s in init_states]
    else:
        jobs = [(int(s), None) for s in (TEST_SEEDS if seeds is None else seeds)]
    it: Iterable = jobs
    if progress:
        from tqdm import tqdm

        it = tqdm(jobs, desc="pushl eval", unit="ep", dynamic_ncols=True)
    results = []
    for seed, st in it:
        interrupts.check()
        r = run_episode(policy, env, seed=seed, init_state=st, max_steps=max_steps)
        results.append(r)
        if on_episode is not None:
            on_episode(r.summary())
        if progress:
            ok = sum(x.success for x in results)
            it.set_postfix(success=f"{ok}/{len(results)}")  # type: ignore[attr-defined]
    per_episode = [r.summary() for r in results]
    return summarize_episodes(per_episode) | {
        "max_steps": max_steps,
        "episodes_block_left_arena": sum(r.block_left_arena for r in results),
        "episodes_stalled": sum(r.stalled for r in results),
        "per_episode": per_episode,
    }
