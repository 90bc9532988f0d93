"""Benchmark: how fast a policy closes in on the Push-L goal, against a baseline (the state
expert that wrote the demonstrations, by default) on the same seeds in the same run.

    python benchmarks/policy_pace.py [--policy fixtures/policy/ours.pt] [--baseline expert]
        [--seeds 5000-5029] [--max-steps 500] [--thresholds 80,60,40,20,10]
        [--candidates N] [--temperature T] [--json]

Each policy runs every seed (``s2r policy eval``'s episodes: stop on success or after
``--max-steps``). Per policy it prints the successes, the mean steps of a success, the median
first step at which the goal distance (mean keypoint distance to the nearer tiling, sim units)
falls below each threshold (with how many episodes got there), the 4-step intervals that are
static / better / worse, the goal distance gained and lost per episode, and the pusher's
median step (:mod:`policy.pushl.pace`). Validation seeds by default: never tune on the test
seeds 100000-100049.

A checkpoint runs with the sampling in its config: a run's EMA snapshot has the training
defaults (1 plan at temperature 0.5), the shipped ``ours.pt`` 8 plans at temperature 1. So
give a snapshot the shipped sampling with ``--candidates 8 --temperature 1`` (as ``s2r policy
eval`` does); the flags apply to ``--policy`` only.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

NAME = "policy_pace"


def _error(message: str) -> int:
    print(f"{NAME}: error: {message}", file=sys.stderr)
    return 2


def pace_row(spec: str, pol, seeds: list[int], max_steps: int, cfg, progress: bool = True) -> dict:
    """Run policy ``pol`` (loaded from ``spec``) on ``seeds`` -> its row (:mod:`policy.pushl.pace`)."""
    from policy.pushl.env import PushLEnv
    from policy.pushl.evaluate import run_episode
    from policy.pushl.pace import episode_pace, summarize_pace

    env = PushLEnv()
    it = seeds
    if progress:
        from tqdm import tqdm

        it = tqdm(seeds, desc=f"pace {Path(spec).name}", unit="ep", dynamic_ncols=True, file=sys.stderr)
    t0 = time.time()
    paces, succ_steps = [], []
    for s in it:
        r = run_episode(pol, env, seed=s, max_steps=max_steps)
        paces.append(episode_pace(r.observations, cfg))
        if r.success:
            succ_steps.append(r.steps)
    summary = summarize_pace(paces, cfg)
    return {"policy": spec, "episodes": len(seeds), "successes": len(succ_steps),
            "mean_steps_success": float(np.mean(succ_steps)) if succ_steps else None,
            **summary, "minutes": (time.time() - t0) / 60.0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default=str(ROOT / "fixtures/policy/ours.pt"),
                    help="a .pt checkpoint or an expert spec (default: the shipped ours)")
    ap.add_argument("--baseline", default="expert", help="the policy it is compared with (default: expert)")
    ap.add_argument("--seeds", default="5000-5029", help="A-B or a comma list (default 5000-5029, validation)")
    ap.add_argument("--max-steps", type=int, default=500, help="steps per episode (default 500, the protocol's)")
    ap.add_argument("--thresholds", default="80,60,40,20,10", help="goal distances, sim units (default 80,60,40,20,10)")
    ap.add_argument("--candidates", default=None, metavar="N",
                    help="--policy checkpoint: plans sampled per call, best by predicted goal distance (default: its config's)")
    ap.add_argument("--temperature", default=None, metavar="T",
                    help="--policy checkpoint: initial-noise temperature (default: its config's)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    from policy.diffusion.config import MAX_CANDIDATES
    from policy.pushl.evaluate import parse_seed_range
    from policy.pushl.pace import PaceConfig
    from policy.pushl.policy import load_policy
    from s2r import argtypes as at
    from s2r.core.errors import S2RError

    try:
        seeds = parse_seed_range(args.seeds)
    except S2RError as exc:
        return _error(str(exc))
    if args.max_steps < 1:
        return _error(f"--max-steps {args.max_steps}: expected an integer >= 1")
    try:
        cfg = PaceConfig(thresholds=tuple(float(x) for x in args.thresholds.split(",") if x.strip()))
    except ValueError:
        return _error(f"--thresholds {args.thresholds!r}: expected a comma list of finite distances > 0 (sim units)")
    sampling: dict = {}
    for flag, key, parse, text in (("--candidates", "candidates", at.int_in(1, MAX_CANDIDATES, "a number of plans"),
                                    args.candidates),
                                   ("--temperature", "temperature", at.nonneg_float(), args.temperature)):
        if text is not None:
            try:
                sampling[key] = parse(text)
            except argparse.ArgumentTypeError as exc:
                return _error(f"{flag}: {exc}")
    specs, policies = (args.baseline, args.policy), []
    for flag, spec, kw in zip(("--baseline", "--policy"), specs, ({}, sampling)):  # both loaded before any episode runs
        try:
            policies.append(load_policy(spec, diffusion=kw or None))
        except S2RError as exc:
            return _error(f"{flag}: {exc}")
    rows = [pace_row(spec, pol, seeds, args.max_steps, cfg, progress=not args.json) for spec, pol in zip(specs, policies)]
    out = {"seeds": args.seeds, "max_steps": args.max_steps, "thresholds": list(cfg.thresholds), "policy_sampling": sampling,
           "rows": [{**r, "first_below": {str(k): v for k, v in r["first_below"].items()}} for r in rows]}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"pace on seeds {args.seeds}, {args.max_steps} steps; goal distance in sim units")
    head = " / ".join(f"{t:g}" for t in cfg.thresholds)
    print(f"| policy | solved | steps per success | first step below {head} (median; reached) "
          "| 4-step intervals static / better / worse | gained / lost per episode | pusher step |")
    print("|---|---|---|---|---|---|---|")
    for i, r in enumerate(rows):
        tag = " (baseline)" if i == 0 else ""
        fb = " / ".join("-" if v["median_step"] is None else f"{v['median_step']:.0f} ({v['reached']})"
                        for v in r["first_below"].values())
        sps = "-" if r["mean_steps_success"] is None else f"{r['mean_steps_success']:.0f}"
        print(f"| {r['policy']}{tag} | {r['successes']}/{r['episodes']} | {sps} | {fb} | "
              f"{100 * r['static']:.0f}% / {100 * r['better']:.0f}% / {100 * r['worse']:.0f}% | "
              f"{r['gained']:.0f} / {r['lost']:.0f} | {r['pusher_step']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
