"""Expert demonstrations for Push-L in the robomimic HDF5 layout.

File layout (written atomically, float32, gzip)::

    /data                       attrs: total (int, sum of num_samples),
                                       env_args (JSON: env name, SPEC constants,
                                       obs layout, expert config, seeds)
    /data/demo_<i>/             attrs: num_samples (T), seed, success,
                                       init_state (8,) float64: the state given to
                                       set_state (before the settling step),
                                       max_reward
    /data/demo_<i>/actions      (T, 2)  pusher targets (u, v), sim units
    /data/demo_<i>/obs/keypoints    (T, 28) both blocks' keypoints (L0 then L1, row-major)
    /data/demo_<i>/obs/agent_pos    (T, 2)  pusher centre (u, v)
    /data/demo_<i>/obs/block_poses  (T, 6)  (u0, v0, theta0, u1, v1, theta1), angles wrapped to [-pi, pi)
    /data/demo_<i>/obs/state        (T, 8)  raw state vector (unwrapped angles)
    /data/demo_<i>/plan_start       (T,)    uint8, 1 where the expert planned from the state
                                            at that step (0: it executed a target planned
                                            at an earlier step); state expert only, files
                                            written since session 8

Observation t is the one the action t was chosen from (obs before the step).
Replaying ``actions`` from ``init_state`` with :class:`policy.pushl.env.PushLEnv`
(``reset(state=init_state)``) reproduces ``obs/state`` to float32 precision.
Only successful episodes are kept.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from policy.pushl.env import PushLConfig
from policy.pushl.evaluate import TEST_SEEDS, EpisodeResult, run_episode
from policy.pushl.task import episode_start, starts_problem
from s2r.core import interrupts
from s2r.core.errors import S2RError
from transforms.sim_mapping import wrap_angle


#: Stop with an error when this many episodes in a row gave no demonstration.
GIVE_UP_AFTER = 100


class _GiveUp(Exception):
    pass


class _Impatient:
    """Wraps the expert; gives up on episodes whose first block is not placed by ``limit`` steps
    (phase 1, unless the state expert is only refining a block already within its phase-2
    tolerance: ``StateExpert.refining``)."""

    def __init__(self, expert, limit: int) -> None:
        self.expert, self.limit = expert, limit
        self.plan_start: list[bool] = []

    def reset(self) -> None:
        self.expert.reset()
        self.plan_start = []

    def act(self, obs, env):
        if env.steps >= self.limit and self.expert.phase == 1 and not getattr(self.expert, "refining", False):
            raise _GiveUp  # (a state expert refining a first block that is already placed goes on)
        a = self.expert.act(obs, env)
        if hasattr(self.expert, "planned"):  # the state expert says whether it planned at this step
            self.plan_start.append(bool(self.expert.planned))
        return a


def _episode(seed: int, max_steps: int, expert: str = "expert", replan_every: int | None = None,
             starts: str = "seed") -> dict[str, Any] | None:
    pol = _Impatient(_worker_policy(expert, replan_every), int(0.56 * max_steps))
    try:
        r: EpisodeResult = run_episode(pol, max_steps=max_steps, **episode_start(seed, starts))
    except _GiveUp:
        return None
    if not r.success or r.steps < 1:  # an episode solved at reset teaches nothing (0 samples)
        return None
    return demo_from_result(r, seed, pol.plan_start if len(pol.plan_start) >= r.steps else None)


def demo_from_result(r: EpisodeResult, seed: int, plan_start: Any = None) -> dict[str, Any]:
    """One episode as a demonstration dict of :func:`write_demos` (sim units, radians; the
    angles of ``block_poses`` wrapped to [-pi, pi)). ``plan_start``: per step, did the actor
    plan from the state there (its first ``r.steps`` entries are kept), or None."""
    T = r.steps
    states = r.states[:T]
    poses = states[:, :6].copy()
    poses[:, [2, 5]] = wrap_angle(poses[:, [2, 5]])
    extra = {"plan_start": np.asarray(plan_start[:T], dtype=np.uint8)} if plan_start is not None else {}
    return {
        **extra,
        "seed": seed,
        "init_state": r.init_state,
        "max_reward": r.max_reward,
        "actions": r.actions[:T],
        "keypoints": r.observations[:T, :28],
        "agent_pos": r.observations[:T, 28:30],
        "block_poses": poses,
        "state": states,
    }


#: The expert of this (worker) process. A per-process cache is the right design here: the
#: pool's workers are forked and get only (seed, max_steps) per task, so each builds its
#: expert once, on its first episode, and reuses it (``reset()`` per episode); with
#: ``workers=1`` the episodes run in this process with the same single expert.
_POLICY: dict = {}


def _worker_policy(expert: str = "expert", replan_every: int | None = None):
    """This process's expert of that kind (see :data:`_POLICY`)."""
    key = (expert, replan_every)
    if key not in _POLICY:
        from policy.pushl.policy import load_expert

        _POLICY[key] = load_expert(expert, replan_every)
    return _POLICY[key]


def _run(args: tuple) -> tuple[int, dict[str, Any] | None]:
    seed, max_steps, expert, replan_every, starts = args
    return seed, _episode(seed, max_steps, expert, replan_every, starts)


class _SeedPrefix:
    """The episodes of seeds ``seed_start, seed_start + 1, ...`` (test seeds skipped), fed in
    any order: ``successes`` holds the successful ones of the unbroken run of finished seeds
    from ``seed_start`` up, in seed order, so the first N of them are the first N
    successful seeds whatever order the workers finished in."""

    def __init__(self, seed_start: int, skip: set[int]) -> None:
        self.next_seed, self.skip = seed_start, skip
        self.pending: dict[int, dict[str, Any] | None] = {}
        self.successes: list[dict[str, Any]] = []
        self.attempted = 0  # seeds in the unbroken finished run
        self._attempted_at: list[int] = []  # attempted when each success joined
        self.arrived_successes = 0

    def add(self, seed: int, result: dict[str, Any] | None) -> None:
        self.pending[seed] = result
        self.arrived_successes += result is not None
        while True:
            while self.next_seed in self.skip:
                self.next_seed += 1
            if self.next_seed not in self.pending:
                return
            res = self.pending.pop(self.next_seed)
            self.next_seed += 1
            self.attempted += 1
            if res is not None:
                self.successes.append(res)
                self._attempted_at.append(self.attempted)

    def attempted_for(self, n: int) -> int:
        """Seeds tried up to and including the ``n``-th success (all finished ones if fewer)."""
        return self._attempted_at[n - 1] if len(self.successes) >= n else self.attempted


def generate_demos(
    out: str | os.PathLike,
    episodes: int,
    seed_start: int = 1000,
    workers: int = 2,
    max_steps: int = 500,
    progress: bool = True,
    checkpoint_every: int = 20,
    expert: str = "expert",
    replan_every: int | None = None,
    starts: str = "seed",
) -> dict[str, Any]:
    """Run the expert from ``seed_start`` upwards until ``episodes`` successes; write them to ``out``.

    ``expert`` / ``replan_every``: the demonstrator (:func:`policy.pushl.policy.load_expert`).
    ``starts``: where each seed's episode starts (:data:`policy.pushl.task.STARTS`: the SPEC
    reset, the same positions with each block at its own angle, or both blocks by the goal);
    recorded in the file's attributes, and each demonstration keeps its ``init_state``.

    The file is (re)written atomically every ``checkpoint_every`` new demonstrations,
    so an interrupted run leaves a valid, smaller file.

    Seeds in the test set (100000..100049) are skipped. Returns a summary dict
    (``demos``, ``attempted``, ``success_rate``, ``total_samples``, ``path``, ``bytes``).
    """
    if episodes < 1:
        raise S2RError(f"--episodes must be >= 1, got {episodes}")
    if workers < 1:
        raise S2RError(f"--workers must be >= 1, got {workers}")
    problem = starts_problem(starts, seed_start)
    if problem:
        raise S2RError(f"--seed-start {seed_start}: {problem}")
    test = set(TEST_SEEDS)

    load_expert_check = _worker_policy(expert, replan_every)  # a bad expert name fails here, before any work
    del load_expert_check

    def seeds() -> Iterator[tuple]:
        s = seed_start
        while True:
            if s not in test:
                yield (s, max_steps, expert, replan_every, starts)
            s += 1

    prefix = _SeedPrefix(seed_start, test)
    arrived = 0
    last_checkpoint = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc="pushl demos", unit="demo", dynamic_ncols=True)
    if workers == 1:
        it = map(_run, seeds())
        pool = None
    else:
        import multiprocessing as mp

        pool = mp.get_context("fork").Pool(workers)
        # unordered: a slow episode (a failure runs all --max-steps) does not hold back the
        # report of the ones after it; _SeedPrefix still keeps the first successful seeds in order
        it = pool.imap_unordered(_run, seeds(), chunksize=1)
    try:
        for seed, res in it:
            interrupts.check()
            arrived += 1
            prefix.add(seed, res)
            n = len(prefix.successes)
            if bar is not None:
                # the bar counts the demonstrations kept (successes of the unbroken run of seeds),
                # so it reaches N when the command is done, not while an earlier seed still runs
                bar.n = min(episodes, n)
                bar.set_postfix(tried=arrived, ok=f"{prefix.arrived_successes / arrived:.0%}",
                                waiting_for=prefix.next_seed)
            if checkpoint_every and n // checkpoint_every > last_checkpoint and n < episodes:
                last_checkpoint = n // checkpoint_every
                write_demos(out, prefix.successes, seed_start=seed_start, attempted=prefix.attempted,
                            max_steps=max_steps, expert=expert, replan_every=replan_every, starts=starts,
                            partial=True)
            if n >= episodes:
                break
            if not prefix.arrived_successes and arrived >= GIVE_UP_AFTER:
                raise S2RError(
                    f"pushl demos: the expert solved none of {arrived} episodes within --max-steps {max_steps}; "
                    f"it needs a few hundred steps (default 500)"
                )
    finally:
        if pool is not None:
            pool.terminate()
        if bar is not None:
            bar.close()
    results = prefix.successes[:episodes]
    attempted = prefix.attempted_for(episodes)
    write_demos(out, results, seed_start=seed_start, attempted=attempted, max_steps=max_steps,
                expert=expert, replan_every=replan_every, starts=starts)
    p = Path(out)
    return {
        "path": str(p),
        "demos": len(results),
        "attempted": attempted,
        "success_rate": len(results) / max(1, attempted),
        "total_samples": int(sum(len(r["actions"]) for r in results)),
        "mean_steps": float(np.mean([len(r["actions"]) for r in results])),
        "bytes": p.stat().st_size,
    }


def write_demos(out: str | os.PathLike, demos: list[dict[str, Any]], **meta: Any) -> None:
    """Write episodes (dicts as produced by the generator) in the robomimic layout, atomically."""
    import h5py

    from s2r.core.atomic import atomic_path

    from policy.pushl.policy import expert_config

    env_args = {
        "env_name": "PushL",
        "type": "s2r.pushl",
        "env_kwargs": asdict(PushLConfig()),
        "obs_layout": {
            "keypoints": "L0 then L1, 7 keypoints each (transforms.blocks.KEYPOINTS order), (u, v) row-major",
            "agent_pos": "pusher centre (u, v)",
            "block_poses": "u0, v0, theta0, u1, v1, theta1 (body origins, angles wrapped to [-pi, pi))",
            "state": "u0, v0, theta0, u1, v1, theta1, agent_u, agent_v (raw angles)",
        },
        "actions": "absolute pusher target (u, v), sim units, 10 Hz",
        "units": "sim units (1 unit = 1 mm by default), radians",
        **meta,
        "expert_config": expert_config(meta.get("expert", "expert"), meta.get("replan_every")),
    }
    kw = dict(compression="gzip", compression_opts=4, shuffle=True)
    with atomic_path(out, suffix=".hdf5") as tmp:
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            total = 0
            for i, d in enumerate(demos):
                g = data.create_group(f"demo_{i}")
                T = len(d["actions"])
                g.attrs["num_samples"] = T
                g.attrs["seed"] = int(d["seed"])
                g.attrs["success"] = True
                g.attrs["max_reward"] = float(d["max_reward"])
                g.attrs["init_state"] = np.asarray(d["init_state"], dtype=np.float64)
                g.create_dataset("actions", data=np.asarray(d["actions"], dtype=np.float32), **kw)
                o = g.create_group("obs")
                for key in ("keypoints", "agent_pos", "block_poses", "state"):
                    o.create_dataset(key, data=np.asarray(d[key], dtype=np.float32), **kw)
                if d.get("plan_start") is not None:
                    g.create_dataset("plan_start", data=np.asarray(d["plan_start"], dtype=np.uint8), **kw)
                total += T
            data.attrs["total"] = total
            data.attrs["env_args"] = json.dumps(env_args)


def read_demos(path: str | os.PathLike) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Read a demonstration file back: (episodes as dicts, env_args)."""
    import h5py

    p = Path(path)
    if not p.is_file():
        raise S2RError(f"demonstration file {p} does not exist")
    out = []
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise S2RError(f"demonstration file {p}: not an HDF5 file ({exc}); expected a robomimic file written by "
                       "`s2r pushl demos`") from None
    with f:
        if "data" not in f:
            raise S2RError(f"{p}: no /data group (not a robomimic demonstration file)")
        env_args = json.loads(f["data"].attrs.get("env_args", "{}"))
        names = sorted(f["data"].keys(), key=lambda n: int(n.split("_")[-1]))
        for n in names:
            g = f["data"][n]
            d = {k: g["obs"][k][()] for k in g["obs"]}
            d["actions"] = g["actions"][()]
            if "plan_start" in g:
                d["plan_start"] = g["plan_start"][()]
            d["seed"] = int(g.attrs["seed"])
            d["init_state"] = g.attrs["init_state"][()]
            d["max_reward"] = float(g.attrs["max_reward"])
            out.append(d)
    return out, env_args


def merge_demo_files(inputs: list[str | os.PathLike], out: str | os.PathLike, limit: int | None = None,
                     max_steps: Sequence[int | None] | None = None) -> int:
    """Concatenate demonstration files (duplicate seeds dropped, sorted by seed); returns the count.

    ``max_steps``: one entry per input, the longest demonstration (control steps at 10 Hz)
    kept from that file, None keeping all; e.g. ``[None, 340]`` keeps every expert
    demonstration and only a policy's successes of at most 340 steps (its faster ones). Each
    source's kept count and cap (and its ``actor`` and ``starts``, where it records them) are
    recorded in the output's ``merged_from``."""
    caps = [None] * len(inputs) if max_steps is None else list(max_steps)
    if len(caps) != len(inputs):
        raise S2RError(f"merge_demo_files: {len(caps)} max_steps entries for {len(inputs)} input files; give one each")
    for c in caps:
        if c is not None and (isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 1):
            raise S2RError(f"merge_demo_files: max_steps entry {c!r} must be a positive integer or None")
    seen: dict[int, dict[str, Any]] = {}
    sources = []
    for p, cap in zip(inputs, caps):
        demos, args = read_demos(p)
        kept = [d for d in demos if cap is None or len(d["actions"]) <= cap]
        sources.append({"file": Path(p).name, "demos": len(demos), "expert": args.get("expert"),
                        **({"max_steps": int(cap), "kept": len(kept)} if cap is not None else {}),
                        **({"actor": args["actor"]} if "actor" in args else {}),  # a policy's own rollouts
                        **({"starts": args["starts"]} if "starts" in args else {})})  # where its episodes started
        for d in kept:
            seen.setdefault(d["seed"], d)
    demos = [seen[k] for k in sorted(seen)]
    if limit is not None:
        demos = demos[:limit]
    write_demos(out, demos, merged_from=sources)
    return len(demos)
