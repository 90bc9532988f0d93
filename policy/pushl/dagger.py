"""On-policy expert labels (DAgger): roll a checkpoint out, let the expert label its states.

For each seed the checkpoint runs as in ``s2r policy eval`` (EMA weights, its own T_a, stop
on success or after ``max_steps``). At every step t where the policy plans (t = 0, T_a,
2 T_a, ...), an exact copy of the simulator at step t (:meth:`PushLEnv.replayed`: positions,
velocities and contact caches, so it continues bit for bit as the episode's env would) is
handed to the expert (default the state expert re-planning every 4 targets, memoryless),
which continues for ``T_p - T_s + 1`` targets, enough to fill one training window
(:mod:`policy.diffusion.collected` for the layout and the file). The expert only labels:
the rollout goes on with the policy's own actions. Units: sim units, control steps,
seconds.

With ``actor = "perturbed-expert"`` the rollouts are the state expert's own with injected
disturbances (:mod:`policy.pushl.perturbed_expert`), labelled at and just after them; the
checkpoint then only gives the window horizons.

Each episode depends only on its seed (the policy's sampling noise is re-seeded at every
reset, as in ``s2r policy eval``), so the file does not depend on the worker count.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from policy.diffusion.dataset import window_indices
from policy.pushl.env import PushLEnv
from policy.pushl.evaluate import refuse_test_seeds, run_episode
from policy.pushl.perturbed_expert import PerturbConfig, PerturbedExpert
from policy.pushl.policy import Policy, expert_config, load_expert, uses_env
from policy.pushl.task import start_state, starts_problem
from s2r.core import interrupts
from s2r.core.errors import S2RError


def check_training_seeds(seeds: Sequence[int]) -> None:
    """Raise :class:`S2RError` if any seed is a test seed (100000..100049): those are for
    evaluation only, never for training data."""
    refuse_test_seeds(seeds, "training data", "others (e.g. 6000-6099)")


def expert_continuation(env: PushLEnv, expert: Policy, n: int) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
    """The expert's first ``n`` targets from the current state of ``env`` (``env`` is stepped:
    pass a copy). Returns observations (m, 30), ``obs[k]`` seen before ``actions[k]`` (m, 2);
    m = n, or fewer when an action reached success (that action is the last, as in a
    demonstration). The expert is reset first."""
    expert.reset()
    obs = env.observation()
    states, actions = [], []
    queue: list[NDArray[np.float64]] = []
    for k in range(n):
        if not queue:
            queue = list(np.asarray(expert.act(obs, env), dtype=float).reshape(-1, 2))
        a = queue.pop(0)
        states.append(obs)
        actions.append(a)
        if k == n - 1:
            break
        obs, _, success, _, _ = env.step(a)
        if success:
            break
    return np.asarray(states, dtype=np.float32), np.asarray(actions, dtype=float)


def assemble_window(history_obs: NDArray[Any], history_actions: NDArray[Any], cont_obs: NDArray[Any],
                    cont_actions: NDArray[Any], t: int, T_s: int, T_p: int) -> dict[str, NDArray[Any]]:
    """One training window at step t.

    Args:
        history_obs: (h, 30) the policy's observations of steps ``t - h + 1 .. t`` (h <= T_s).
        history_actions: (h - 1, 2) the policy's actions at steps ``t - h + 1 .. t - 1``.
        cont_obs, cont_actions: (m, 30), (m, 2) :func:`expert_continuation` from step t
            (``cont_obs[0]`` is the observation of step t).

    Returns ``states`` (T_p, 30) float32, ``actions`` (T_p, 2) float32, ``valid`` (T_p,) and
    ``expert`` (T_p,) bool (True where the action is the expert's label), laid out by
    :func:`policy.diffusion.dataset.window_indices`: the window starts at step
    ``t - T_s + 1``; steps outside the trajectory repeat its first / last step, invalid.
    """
    h = len(history_obs)
    S = np.concatenate([np.asarray(history_obs, np.float32)[:-1], np.asarray(cont_obs, np.float32)])
    A = np.concatenate([np.asarray(history_actions, float).reshape(-1, 2), np.asarray(cont_actions, float)])
    start = np.array([h - T_s])  # step t - T_s + 1, relative to the first stored step t - h + 1
    idx, valid = window_indices(start, np.array([0]), np.array([len(S) - 1]), T_p)
    idx, valid = idx[0], valid[0]
    return {
        "states": S[idx],
        "actions": A[idx].astype(np.float32),
        "valid": valid,
        "expert": valid & (np.arange(T_p) >= T_s - 1),
    }


class Labeller:
    """Wraps a learned policy for :func:`policy.pushl.evaluate.run_episode`: acts with the
    policy and, at every T_a-th step, labels the state with the expert (in a replayed copy
    of the env; the episode's env is never touched). Call :meth:`begin` before each episode."""

    uses_env = True

    def __init__(self, policy: Any, expert: Policy, T_s: int, T_a: int, T_p: int) -> None:
        self.policy, self.expert = policy, expert
        self.T_s, self.T_a, self.T_p = T_s, T_a, T_p
        self.begin(np.zeros(8))

    def begin(self, init_state: NDArray[np.float64]) -> None:
        self.init_state = np.asarray(init_state, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.policy.reset()
        self.obs: list[NDArray[np.float32]] = []
        self.actions: list[NDArray[np.float64]] = []
        self.windows: list[dict[str, Any]] = []
        self.label_seconds = 0.0

    def act(self, obs: NDArray[np.float64], env: PushLEnv) -> NDArray[np.float64]:
        t = len(self.actions)
        self.obs.append(np.asarray(obs, dtype=np.float32))  # as the policy sees it (runtime.DiffusionPolicy.act)
        a = np.asarray(self.policy.act(obs, env if uses_env(self.policy) else None), dtype=float).reshape(2)
        # an actor that knows where its states leave the expert's path (PerturbedExpert) says which to label
        if t % self.T_a == 0 and getattr(self.policy, "label_at", lambda _t: True)(t):
            self._label(t)
        self.actions.append(a)
        return a

    def _label(self, t: int) -> None:
        t0 = time.perf_counter()
        replica = PushLEnv.replayed(self.init_state, np.asarray(self.actions[:t]).reshape(-1, 2))
        cont_obs, cont_act = expert_continuation(replica, self.expert, self.T_p - self.T_s + 1)
        first = max(0, t - self.T_s + 1)
        w = assemble_window(np.stack(self.obs[first : t + 1]), np.asarray(self.actions[first:t]).reshape(-1, 2),
                            cont_obs, cont_act, t, self.T_s, self.T_p)
        w["step"] = t
        self.windows.append(w)
        self.label_seconds += time.perf_counter() - t0


@dataclass(frozen=True)
class CollectSettings:
    """What one collection run uses (recorded in the file)."""

    checkpoint: str
    max_steps: int = 500
    expert: str = "expert"
    replan_every: int | None = 4
    actor: str = "policy"  # "policy": the checkpoint; "perturbed-expert": the expert with disturbances
    perturb: PerturbConfig | None = None  # the disturbances of the perturbed-expert actor
    starts: str = "seed"  # where rollouts start: policy.pushl.task.STARTS


#: rollout actors of :func:`collect`
ACTORS = ("policy", "perturbed-expert")


#: This (worker) process's labeller per settings (spawned workers build it on their first episode).
_LABELLER: dict[CollectSettings, Labeller] = {}


def _labeller(st: CollectSettings) -> Labeller:
    if st not in _LABELLER:
        if st.actor == "perturbed-expert":
            from policy.diffusion.checkpoint import load_checkpoint
            from policy.diffusion.config import policy_config_from_dict

            cfg = policy_config_from_dict(load_checkpoint(st.checkpoint)["policy_config"])  # the window horizons
            actor: Any = PerturbedExpert(load_expert(st.expert, st.replan_every), st.perturb)
        else:
            from policy.diffusion.runtime import load_policy_from_checkpoint

            actor = load_policy_from_checkpoint(st.checkpoint)
            cfg = actor.cfg
        _LABELLER[st] = Labeller(actor, load_expert(st.expert, st.replan_every), cfg.T_s, cfg.T_a, cfg.T_p)
    return _LABELLER[st]


def collect_episode(seed: int, st: CollectSettings) -> dict[str, Any]:
    """One rollout of the checkpoint from ``seed`` with its labelled windows."""
    lab = _labeller(st)
    init = start_state(int(seed), st.starts)
    if hasattr(lab.policy, "seed_episode"):
        lab.policy.seed_episode(int(seed))  # the disturbances depend on the seed only
    lab.begin(init)
    r = run_episode(lab, PushLEnv(), init_state=init, max_steps=st.max_steps)
    return {
        "seed": int(seed), "init_state": init, "success": bool(r.success), "steps": int(r.steps),
        "max_reward": float(r.max_reward), "actions": r.actions, "windows": lab.windows,
        "label_seconds": lab.label_seconds, "disturbances": len(getattr(lab.policy, "disturbed", [])),
    }


def _run(args: tuple[int, CollectSettings]) -> dict[str, Any]:
    return collect_episode(*args)


def collect(checkpoint: str | Path, seeds: Sequence[int], out: str | Path, max_steps: int = 500, workers: int = 1,
            expert: str = "expert", replan_every: int | None = 4, progress: bool = True,
            actor: str = "policy", perturb: PerturbConfig | None = None, starts: str = "seed") -> dict[str, Any]:
    """Roll ``checkpoint`` out on ``seeds`` (test seeds refused), label, write ``out``
    (:func:`policy.diffusion.collected.write_collected`); returns the counts.

    With ``actor = "perturbed-expert"`` the rollouts are the expert's with the disturbances
    of ``perturb`` (:mod:`policy.pushl.perturbed_expert`; default :class:`PerturbConfig`),
    labelled at the disturbed steps and just after them; ``checkpoint`` then only gives the
    window horizons (T_s, T_a, T_p) of the policy the windows are for.

    ``starts`` (:data:`policy.pushl.task.STARTS`): ``"seed"``, the SPEC reset of each seed,
    ``"independent-angles"`` (:func:`policy.pushl.task.independent_angles_state`: each block at
    its own angle; seeds > 50) or ``"near-goal"`` (:func:`policy.pushl.task.near_goal_state`);
    recorded in the file.

    Raises:
        S2RError: test seeds, bad counts, an unknown expert or actor, a bad checkpoint or
            perturbation setting.
    """
    from policy.diffusion.checkpoint import file_sha256, load_checkpoint
    from policy.diffusion.collected import CollectedWindows, write_collected
    from policy.diffusion.config import policy_config_from_dict

    seeds = [int(s) for s in seeds]
    check_training_seeds(seeds)  # also refuses an empty list
    problem = starts_problem(starts, min(seeds))
    if problem:
        raise S2RError(problem)
    if max_steps < 1 or workers < 1:
        raise S2RError(f"--max-steps ({max_steps}) and --workers ({workers}) must be >= 1")
    ckpt = load_checkpoint(checkpoint)
    pcfg = policy_config_from_dict(ckpt["policy_config"])
    load_expert(expert, replan_every)  # an unknown expert fails here, before any work
    if actor not in ACTORS:
        raise S2RError(f"actor {actor!r}: expected one of {', '.join(ACTORS)}")
    if actor == "perturbed-expert":
        perturb = perturb or PerturbConfig()
        perturb.validate()
    else:
        perturb = None
    st = CollectSettings(str(checkpoint), int(max_steps), expert, replan_every, actor, perturb, starts)
    t_start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(seeds), desc="policy collect", unit="ep", dynamic_ncols=True)
    jobs = [(s, st) for s in seeds]
    pool = None
    if workers == 1:
        it = map(_run, jobs)
    else:
        import multiprocessing as mp

        # spawn, not fork: a worker forked after torch has run in this process waits forever on a
        # lock inherited from it (seen with the shipped-size checkpoints: futex wait, 0% CPU)
        pool = mp.get_context("spawn").Pool(min(workers, len(seeds)))
        it = pool.imap(_run, jobs, chunksize=1)
    eps: list[dict[str, Any]] = []
    try:
        for ep in it:
            interrupts.check()
            eps.append(ep)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(windows=sum(len(e["windows"]) for e in eps),
                                ok=f"{sum(e['success'] for e in eps)}/{len(eps)}")
    finally:
        if pool is not None:
            pool.terminate()
        if bar is not None:
            bar.close()
    wins = [w for e in eps for w in e["windows"]]
    T_p = pcfg.T_p
    label_s = float(sum(e["label_seconds"] for e in eps))
    stack = (lambda k, shape, dt: np.stack([w[k] for w in wins]).astype(dt) if wins else np.zeros(shape, dt))
    expert_cfg = expert_config(expert, replan_every)
    counts = {
        "episodes": len(eps), "windows": len(wins), "successes": int(sum(e["success"] for e in eps)),
        "labels": len(wins), "expert_targets_per_label": T_p - pcfg.T_s + 1,
        "rollout_steps": int(sum(e["steps"] for e in eps)), "label_seconds": round(label_s, 3),
        "actor": actor, "disturbances": int(sum(e["disturbances"] for e in eps)),
    }
    attrs = {
        "checkpoint": str(checkpoint), "checkpoint_sha256": file_sha256(checkpoint), "variant": pcfg.variant,
        "T_s": pcfg.T_s, "T_a": pcfg.T_a, "T_p": T_p, "seeds": np.asarray(seeds, dtype=np.int64),
        "max_steps": int(max_steps), "expert": expert, "expert_config": json.dumps(expert_cfg, default=str),
        "replan_every": -1 if replan_every is None else int(replan_every), "workers": int(workers), **counts,
        "perturb_config": json.dumps(asdict(perturb) if perturb is not None else None), "starts": starts,
    }
    cw = CollectedWindows(
        states=stack("states", (0, T_p, pcfg.state_dim), np.float32),
        actions=stack("actions", (0, T_p, pcfg.action_dim), np.float32),
        valid=stack("valid", (0, T_p), bool), expert=stack("expert", (0, T_p), bool),
        episode=np.asarray([i for i, e in enumerate(eps) for _ in e["windows"]], dtype=np.int32),
        step=np.asarray([w["step"] for w in wins], dtype=np.int32),
        rollouts={
            "seed": np.asarray([e["seed"] for e in eps], dtype=np.int64),
            "init_state": np.asarray([e["init_state"] for e in eps], dtype=np.float64).reshape(-1, 8),
            "success": np.asarray([e["success"] for e in eps], dtype=bool),
            "steps": np.asarray([e["steps"] for e in eps], dtype=np.int32),
            "max_reward": np.asarray([e["max_reward"] for e in eps], dtype=np.float64),
            "actions": np.concatenate([np.asarray(e["actions"], float).reshape(-1, 2) for e in eps]),
            "episode_ends": np.cumsum([e["steps"] for e in eps]).astype(np.int64),
        },
        attrs=attrs,
    )
    path = write_collected(out, cw)
    return {
        "path": str(path), **counts,
        "seconds_per_label": round(label_s / len(wins), 4) if wins else None,
        "labels_per_second": round(len(wins) / label_s, 3) if label_s > 0 else None,
        "workers": int(workers), "wall_s": round(time.perf_counter() - t_start, 2),
        "checkpoint": str(checkpoint), "fingerprint": cw.fingerprint,
    }
