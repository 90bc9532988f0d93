"""Lever data: a checkpoint's own successful rollouts as demonstrations (self-imitation).

    python benchmarks/self_demos.py --checkpoint fixtures/policy/ours.pt --seeds 8000-8399
        --out runs/self/self_400.hdf5 [--merge-with runs/demos_ps/ps_200.hdf5] [--max-steps 500]
        [--keep-max-steps 340] [--workers 2] [--candidates 8 --temperature 1] [--json]

Rolls ``--checkpoint`` out on training seeds as ``s2r policy eval`` does (its own sampling,
EMA weights, 500 steps, the noise re-seeded at each reset, so an episode depends only on its
seed), keeps the episodes that succeed and writes them in the robomimic layout of
``s2r pushl demos`` (:func:`policy.pushl.demos.write_demos`; sim units, 10 Hz), with
``plan_start`` set at the steps where the policy planned (t = 0, T_a, 2 T_a, ...), so
``s2r policy train --windows plan-starts`` reads them as it reads the expert's. The best of
the policy's candidate plans (ranked by their predicted goal distance) is what ran, so the
file holds that ranking's choices, and only the ones that ended in success.
``--merge-with`` writes the union with a demonstrations file instead (duplicate seeds
dropped, sorted by seed), ready for ``--data``. ``--keep-max-steps N`` writes only the
successes of at most N steps (the faster ones; session 29 kept those of <= 340 steps).
``--starts independent-angles`` starts each seed's episode with each block at its own angle
(:func:`policy.pushl.task.independent_angles_state`; the SPEC reset gives both one angle).
Test seeds (100000-100049) and the
validation seeds the levers are judged on (5000-5999) are refused. Session 28's row in
``benchmarks/policy_levers.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from policy.pushl.task import STARTS, STARTS_HELP, starts_problem  # noqa: E402  (where each seed's episode starts)

#: seeds the levers are judged on (``benchmarks/policy_levers.md``): never training data here
VALIDATION_SEEDS = range(5000, 6000)

_POLICY: dict[tuple, Any] = {}  # this process's policy per (checkpoint, sampling)


def _episode(args: tuple[str, dict[str, Any], int, int, str]) -> tuple[int, Any]:
    """Worker: one rollout of the checkpoint (loaded once per process) from the seed's start
    (``starts``: :data:`STARTS`)."""
    import torch

    from policy.diffusion.runtime import load_policy_from_checkpoint
    from policy.pushl.evaluate import run_episode

    checkpoint, sampling, seed, max_steps, starts = args
    key = (checkpoint, tuple(sorted(sampling.items())))
    if key not in _POLICY:
        torch.set_num_threads(1)
        _POLICY[key] = load_policy_from_checkpoint(checkpoint, diffusion=sampling)
    pol = _POLICY[key]
    from policy.pushl.task import episode_start

    return seed, (run_episode(pol, max_steps=max_steps, **episode_start(seed, starts)), pol.cfg.T_a)


def collect_successes(checkpoint: str, seeds: list[int], max_steps: int = 500, workers: int = 1,
                      progress: bool = True, sampling: dict[str, Any] | None = None,
                      starts: str = "seed") -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(demonstration dicts of the successful episodes in seed order, one summary per episode).
    ``sampling``: :func:`policy.diffusion.config.with_sampling` keywords replacing the
    checkpoint's own (e.g. ``{"candidates": 8, "temperature": 1.0}`` for an EMA snapshot).
    ``starts``: one of :data:`policy.pushl.task.STARTS` (:func:`policy.pushl.task.start_state`
    says where each starts)."""
    if starts not in STARTS:
        raise ValueError(f"starts must be one of {STARTS}, got {starts!r}")
    import numpy as np
    from tqdm import tqdm

    from policy.pushl.demos import demo_from_result

    jobs = [(checkpoint, dict(sampling or {}), s, max_steps, starts) for s in seeds]
    pool = None
    if workers == 1:
        it = map(_episode, jobs)
    else:
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(min(workers, len(jobs)))  # spawn: torch and fork do not mix
        it = pool.imap_unordered(_episode, jobs)
    done: dict[int, tuple[dict[str, Any], dict[str, Any] | None]] = {}  # seed -> (summary, demonstration)
    ok = 0
    bar = tqdm(total=len(jobs), desc="self demos", unit="ep", dynamic_ncols=True, disable=not progress)
    try:
        for seed, (r, T_a) in it:  # a failure's arrays are dropped here, not kept to the end
            demo = demo_from_result(r, seed, np.arange(r.steps) % T_a == 0) if r.success and r.steps >= 1 else None
            done[seed] = ({"seed": seed, "success": r.success, "steps": r.steps,
                           "max_reward": round(r.max_reward, 4)}, demo)
            ok += demo is not None
            bar.update(1)
            bar.set_postfix(success=f"{ok}/{len(done)}")
    finally:
        bar.close()
        if pool is not None:
            pool.terminate()
    log = [done[s][0] for s in seeds]
    return [d for s in seeds if (d := done[s][1]) is not None], log


def main(argv: list[str] | None = None) -> int:
    from policy.pushl.dagger import check_training_seeds
    from policy.pushl.evaluate import parse_seed_range

    from s2r.core.errors import S2RError

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="policy checkpoint (its sampling settings are used)")
    ap.add_argument("--seeds", required=True, help="training seeds, e.g. 8000-8399 (not 5000-5999, not the test seeds)")
    ap.add_argument("--out", required=True, help="demonstrations file to write (HDF5, robomimic layout)")
    ap.add_argument("--merge-with", default=None, metavar="DEMOS", help="write the union with this demonstrations file")
    ap.add_argument("--max-steps", type=int, default=500)
    ap.add_argument("--keep-max-steps", type=int, default=None, metavar="N",
                    help="write only the successes of at most N steps (default: all)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--candidates", type=int, default=None,
                    help="plans per call, replacing the checkpoint's (an EMA snapshot holds 1; ours.pt 8)")
    ap.add_argument("--temperature", type=float, default=None, help="initial-noise temperature, replacing the checkpoint's")
    ap.add_argument("--starts", choices=STARTS, default="seed", help=STARTS_HELP)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    try:
        seeds = parse_seed_range(a.seeds)
        check_training_seeds(seeds)
        val = sorted(set(seeds) & set(VALIDATION_SEEDS))
        if val:
            raise S2RError(f"--seeds: {len(val)} seed(s) from {val[0]} on lie in 5000-5999, the validation seeds the "
                           "levers are judged on; collect on others (e.g. 8000-8399)")
        problem = starts_problem(a.starts, min(seeds))
        if problem:
            raise S2RError(f"--seeds: {problem}")
        if not 1 <= a.max_steps <= 10000 or not 1 <= a.workers <= 64:
            raise S2RError(f"--max-steps ({a.max_steps}) must be in 1..10000 and --workers ({a.workers}) in 1..64")
        if a.keep_max_steps is not None and not 1 <= a.keep_max_steps <= a.max_steps:
            raise S2RError(f"--keep-max-steps ({a.keep_max_steps}) must be in 1..--max-steps ({a.max_steps})")
        if a.candidates is not None and not 1 <= a.candidates <= 64:
            raise S2RError(f"--candidates ({a.candidates}) must be in 1..64")
        if a.temperature is not None and not (math.isfinite(a.temperature) and 0 <= a.temperature <= 10):
            raise S2RError(f"--temperature ({a.temperature}) must be a finite number in 0..10")
        sampling = {k: v for k, v in (("candidates", a.candidates), ("temperature", a.temperature)) if v is not None}
        ck = Path(a.checkpoint)
        if not ck.is_file():
            raise S2RError(f"--checkpoint {ck}: no such file")
        from policy.diffusion.runtime import load_policy_from_checkpoint

        load_policy_from_checkpoint(ck, diffusion=sampling)  # a foreign or broken checkpoint fails here, before any rollout
        if a.merge_with is not None:
            from policy.pushl.demos import read_demos

            read_demos(a.merge_with)  # refused before any rollout
        out = Path(a.out)
        if not out.parent.is_dir() or not os.access(out.parent, os.W_OK):
            raise S2RError(f"--out {out}: its folder {out.parent} does not exist or is not writable")
    except S2RError as exc:
        print(f"self_demos: {exc}", file=sys.stderr)
        return 2
    from policy.pushl.demos import merge_demo_files, write_demos

    t0 = time.perf_counter()
    demos, log = collect_successes(str(ck), seeds, a.max_steps, a.workers, sampling=sampling, starts=a.starts)
    minutes = (time.perf_counter() - t0) / 60
    if a.keep_max_steps is not None:
        demos = [d for d in demos if len(d["actions"]) <= a.keep_max_steps]
    meta = {"actor": f"policy:{ck}", "sampling": sampling, "self_imitation_seeds": a.seeds, "starts": a.starts,
            "max_steps": a.max_steps,
            **({"keep_max_steps": a.keep_max_steps} if a.keep_max_steps is not None else {})}
    if a.merge_with is None:
        write_demos(out, demos, **meta)
    else:
        with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
            own = Path(tmp) / "self.hdf5"
            write_demos(own, demos, **meta)
            merge_demo_files([a.merge_with, own], out)
    ok = [e["steps"] for e in log if e["success"]]  # every success's length, written or not
    res = {"out": str(out), "episodes": len(log), "successes": len(ok), "written": len(demos),
           "keep_max_steps": a.keep_max_steps,
           "mean_steps_success": round(sum(ok) / len(ok), 1) if ok else None,
           "steps_written": int(sum(len(d["actions"]) for d in demos)), "minutes": round(minutes, 1), "workers": a.workers,
           "merged_with": a.merge_with, "starts": a.starts, "per_episode": log}
    if a.json:
        print(json.dumps(res))
    else:
        kept = f", {len(demos)} of <= {a.keep_max_steps} steps written" if a.keep_max_steps is not None else ""
        print(f"self demos: {len(ok)} of {len(log)} rollouts succeeded (mean {res['mean_steps_success']} steps{kept}) "
              f"-> {out} in {minutes:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
