"""Benchmark: is a Push-L expert a function of the state? The legacy planner (with memory)
against the state expert, measured in the same run.

    python benchmarks/expert_consistency.py [--demos fixtures/demos/pushl_expert_200.hdf5]
        [--legacy-demos OLD.hdf5] [--states 200] [--seeds 100000-100049] [--replan-every 4]
        [--workers 2] [--json] [--md benchmarks/expert_consistency.md]

Per expert (``expert``: :class:`policy.pushl.expert_state.StateExpert`; ``expert-legacy``:
:class:`policy.pushl.expert.ExpertPolicy`, measured only when ``--legacy-demos`` names
demonstrations it made):

1. **label gap** at ``--states`` states of its demonstrations (5 per demo, the same random
   picks for both): the exact simulator state is reached by replaying the demo's actions
   from its ``init_state``; a freshly reset expert is asked for ``K`` targets from it; the
   first is compared with the demo's own target at that step (sim units), and the K-target
   mean with the demo's next K. The demonstrations are what the expert did *with* its
   memory, so the gap is "memoryless vs remembered".
2. **memoryless closed loop**: the expert reset every ``K`` steps (``--replan-every``: what
   a policy with T_a = K sees), on ``--seeds`` within 500 steps;
3. **as shipped**: the expert's own schedule (the legacy planner with its memory; the
   state expert re-plans from the state every ``StateExpertConfig.replan_every`` steps).

Reproduces the numbers in ``benchmarks/expert_consistency.md`` and ``../shared/tools/
expert_consistency.py`` for the legacy planner.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def label_gaps(expert: str, demos: Path, states: int, k: int, seed: int = 0) -> dict:
    """Median / p90 first-target gap and median K-target gap (sim units) at demo states."""
    import h5py
    import numpy as np
    from tqdm import tqdm

    from policy.pushl.env import PushLEnv
    from policy.pushl.policy import load_expert

    # reset + k act calls = k targets from this state with no memory (the legacy planner
    # unwrapped; the state expert re-plans after k targets anyway)
    pol = load_expert(expert, replan_every=k if expert == "expert" else None)
    env, rng = PushLEnv(), np.random.default_rng(seed)
    d1, dk = [], []
    with h5py.File(demos, "r") as f:
        names = sorted(f["data"].keys(), key=lambda n: int(n.split("_")[-1]))[: max(1, states // 5)]
        for name in tqdm(names, desc=f"label gap {expert}", unit="demo", dynamic_ncols=True):
            g = f["data"][name]
            A = g["actions"][:]
            n = len(A)
            if n < k + 4:
                continue
            env.reset(state=g.attrs["init_state"])
            picks = set(rng.choice(np.arange(2, n - k - 1), min(5, n - k - 3), replace=False).tolist())
            obs = env.observation()
            for t in range(n):
                if t in picks:
                    pol.reset()
                    lab = np.array([pol.act(obs, env) for _ in range(k)])
                    d1.append(float(np.linalg.norm(lab[0] - A[t])))
                    dk.append(float(np.linalg.norm(lab - A[t : t + k], axis=1).mean()))
                obs, *_ = env.step(A[t])
    d1a = np.array(d1)
    return {
        "states": len(d1),
        "first_median": float(np.median(d1a)),
        "first_p90": float(np.percentile(d1a, 90)),
        "first_over_20": float(np.mean(d1a > 20.0)),
        "first_exact": float(np.mean(d1a < 1e-6)),
        f"mean{k}_median": float(np.median(dk)),
    }


def _episode(job: tuple) -> dict:
    expert, replan_every, seed, max_steps = job
    from policy.pushl.evaluate import run_episode
    from policy.pushl.policy import load_expert

    r = run_episode(load_expert(expert, replan_every), seed=seed, max_steps=max_steps)
    return {"seed": seed, "success": r.success, "score": r.max_reward, "steps": r.steps}


def closed_loop(expert: str, replan_every: int | None, seeds: list[int], workers: int, max_steps: int = 500) -> dict:
    """Success rate and mean score of ``expert`` on ``seeds`` (``replan_every``: None = as shipped)."""
    import multiprocessing as mp

    import numpy as np
    from tqdm import tqdm

    jobs = [(expert, replan_every, s, max_steps) for s in seeds]
    label = f"{expert} {'memoryless K=' + str(replan_every) if replan_every else 'as shipped'}"
    with mp.get_context("fork").Pool(workers) as pool:
        res = list(tqdm(pool.imap(_episode, jobs), total=len(jobs), desc=label, unit="ep", dynamic_ncols=True))
    ok = [r for r in res if r["success"]]
    return {
        "episodes": len(res),
        "success_rate": len(ok) / len(res),
        "mean_score": float(np.mean([r["score"] for r in res])),
        "mean_steps_success": float(np.mean([r["steps"] for r in ok])) if ok else None,
        "failed_seeds": [r["seed"] for r in res if not r["success"]],
    }


def main(argv: list[str] | None = None) -> int:
    from s2r import argtypes as at
    from s2r.core.errors import S2RError

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos", type=Path, default=ROOT / "fixtures/demos/pushl_expert_200.hdf5",
                    help="demonstrations of the state expert")
    ap.add_argument("--legacy-demos", type=Path, default=None,
                    help="demonstrations of the legacy planner (e.g. `git show a5b37f6:fixtures/demos/pushl_expert_200.hdf5`)")
    ap.add_argument("--states", type=at.int_in(5, 100000, "a number of demo states"), default=200)
    ap.add_argument("--seeds", default="100000-100049", help="closed-loop seeds A-B or a comma list")
    ap.add_argument("--replan-every", type=at.int_in(1, 64, "a number of steps"), default=4)
    ap.add_argument("--workers", type=at.int_in(1, 64, "a number of processes"), default=2)
    ap.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    ap.add_argument("--md", type=Path, default=None, help="also write the Markdown table here")
    args = ap.parse_args(argv)
    from policy.pushl.evaluate import parse_seed_range

    try:
        seeds = parse_seed_range(args.seeds)
        for p in [args.demos] + ([args.legacy_demos] if args.legacy_demos else []):
            if not p.is_file():
                raise S2RError(f"demonstrations {p}: no such file")
    except S2RError as exc:
        print(f"expert_consistency: error: {exc}", file=sys.stderr)
        return 2
    rows = []
    experts = ([("expert-legacy", args.legacy_demos)] if args.legacy_demos else []) + [("expert", args.demos)]
    for name, demos in experts:
        t0 = time.time()
        row = {"expert": name, "demos": str(demos)}
        row["label_gap"] = label_gaps(name, demos, args.states, args.replan_every)
        row["memoryless"] = closed_loop(name, args.replan_every, seeds, args.workers)
        row["as_shipped"] = (row["memoryless"] if name == "expert" and _shipped_k() == args.replan_every
                             else closed_loop(name, None, seeds, args.workers))
        row["minutes"] = (time.time() - t0) / 60
        rows.append(row)
    out = {"seeds": args.seeds, "replan_every": args.replan_every, "machine": platform.processor() or platform.machine(),
           "rows": rows}
    k = args.replan_every
    lines = [
        f"| expert | label gap, first target: median / p90 (sim units) | > 20 units | mean of {k}: median "
        f"| memoryless, re-planned every {k}: success / score | as shipped: success / score | minutes |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        g, m, s = r["label_gap"], r["memoryless"], r["as_shipped"]
        lines.append(
            f"| {r['expert']} | {g['first_median']:.1f} / {g['first_p90']:.1f} ({g['states']} states) | "
            f"{g['first_over_20']:.0%} | {g[f'mean{k}_median']:.1f} | {m['success_rate']:.2f} / {m['mean_score']:.3f} | "
            f"{s['success_rate']:.2f} / {s['mean_score']:.3f} | {r['minutes']:.1f} |"
        )
    table = "\n".join(lines)
    if args.md:
        args.md.write_text(table + "\n")
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(table)
    return 0


def _shipped_k() -> int | None:
    from policy.pushl.expert_state import StateExpertConfig

    return StateExpertConfig().replan_every


if __name__ == "__main__":
    sys.exit(main())
