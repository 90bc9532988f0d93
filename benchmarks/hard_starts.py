"""Benchmark: policies on jittered copies of the 12 closed-loop configurations (the pure
simulation), the first policy the baseline, each other one paired with it episode by episode.

    python benchmarks/hard_starts.py [--policy fixtures/policy/ours.pt --policy OTHER.pt ...]
        [--configs fixtures/eval/closed_loop_12.json] [--copies 10] [--seed 34]
        [--max-steps 500] [--workers 2] [--save-starts FILE] [--json]

The 12 configurations are hand-picked hard starts, judged once each by
``benchmarks/closed_loop.py``; 12 episodes separate little, and choosing a lever on them fits
the evaluation set. This runs ``--copies`` jittered copies of each
(:func:`policy.pushl.jitter.jittered_starts`: blocks moved up to 15 units and 0.2 rad, the
pusher up to 20 units) in the pure simulation (:func:`policy.pushl.evaluate.evaluate_policy`,
no rendering), one process per policy (``--workers`` at a time; each reports every 10 episodes
on stderr), and prints per configuration
the successes of each policy, then each policy's total, mean score and the exact McNemar test
against the first (:func:`policy.pushl.paired.paired_successes`); ``--json`` rows also hold
each episode (start name, success, max reward, steps, in start order), so runs of different
sessions on the same ``--seed`` can be paired. Screen on these, judge the 12 after; a
sampling or checkpoint chosen on one ``--seed`` is judged again on a fresh one (session 37:
``ours.pt``, whose sampler was chosen on seed 34's 85/120, made 77/120 on seed 37).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _evaluate(spec: str, starts: list[list[float]], max_steps: int) -> dict[str, Any]:
    """One policy on the starts (a worker process)."""
    from policy.pushl.evaluate import evaluate_policy
    from policy.pushl.policy import load_policy

    t0 = time.perf_counter()
    done = {"episodes": 0, "solved": 0}

    def progress(summary: dict[str, Any]) -> None:  # one line every 10 episodes (processes share stderr)
        done["episodes"] += 1
        done["solved"] += bool(summary["success"])
        if done["episodes"] % 10 == 0 or done["episodes"] == len(starts):
            print(f"hard_starts: {Path(spec).name}: {done['episodes']}/{len(starts)} episodes, {done['solved']} solved, "
                  f"{(time.perf_counter() - t0) / 60.0:.1f} min", file=sys.stderr, flush=True)

    res = evaluate_policy(load_policy(spec), init_states=starts, max_steps=max_steps, on_episode=progress)
    return res | {"policy": spec, "minutes": (time.perf_counter() - t0) / 60.0}


def main(argv: list[str] | None = None) -> int:
    from policy.pushl.jitter import jittered_starts

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", action="append", default=None,
                    help="a policy spec (checkpoint path or expert name); repeat it; the first is the baseline "
                         "(default: the shipped fixtures/policy/ours.pt alone)")
    ap.add_argument("--configs", type=Path, default=ROOT / "fixtures/eval/closed_loop_12.json")
    ap.add_argument("--copies", type=int, default=10, help="jittered copies of each configuration (default 10)")
    ap.add_argument("--seed", type=int, default=34, help="seed of the jitter (default 34, session 34's set)")
    ap.add_argument("--max-steps", type=int, default=500)
    ap.add_argument("--workers", type=int, default=2, help="policies evaluated at a time, one process each")
    ap.add_argument("--save-starts", type=Path, default=None, help="also write the jittered starts (JSON) here")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    policies = args.policy or [str(ROOT / "fixtures/policy/ours.pt")]
    for flag, v in (("--copies", args.copies), ("--max-steps", args.max_steps), ("--workers", args.workers)):
        if v < 1:
            print(f"hard_starts: error: {flag} {v}: expected an integer >= 1", file=sys.stderr)
            return 2
    for spec in policies:
        if spec.endswith(".pt") and not Path(spec).is_file():
            print(f"hard_starts: error: --policy {spec}: no such file", file=sys.stderr)
            return 2
    if args.save_starts is not None and not args.save_starts.parent.is_dir():
        print(f"hard_starts: error: --save-starts {args.save_starts}: its folder does not exist", file=sys.stderr)
        return 2
    from policy.pushl.evaluate import load_named_init_states
    from policy.pushl.paired import paired_successes
    from s2r.core.errors import S2RError

    try:
        named = load_named_init_states(args.configs)
    except S2RError as exc:
        print(f"hard_starts: error: {exc}", file=sys.stderr)
        return 2
    starts = jittered_starts(named, args.copies, args.seed)
    if args.save_starts is not None:
        from s2r.core.atomic import write_text_atomic

        write_text_atomic(args.save_starts, json.dumps([{"name": n, "state": s.tolist()} for n, s in starts], indent=0))
    states = [s.tolist() for _, s in starts]
    print(f"hard_starts: {len(policies)} policies on {len(starts)} jittered starts ({args.copies} of each of "
          f"{len(named)}, seed {args.seed}), {args.workers} at a time", file=sys.stderr)
    try:
        with ProcessPoolExecutor(max_workers=min(args.workers, len(policies))) as ex:
            results = list(ex.map(_evaluate, policies, [states] * len(policies), [args.max_steps] * len(policies)))
    except S2RError as exc:
        print(f"hard_starts: error: {exc}", file=sys.stderr)
        return 2
    names = [n for n, _ in named]
    ok0 = [e["success"] for e in results[0]["per_episode"]]
    rows = []
    for r in results:
        ok = [e["success"] for e in r["per_episode"]]
        rows.append({"policy": r["policy"], "episodes": r["episodes"], "successes": r["successes"],
                     "mean_score": r["mean_score"], "minutes": r["minutes"],
                     "per_configuration": {n: sum(ok[i * args.copies:(i + 1) * args.copies]) for i, n in enumerate(names)},
                     "paired_with_baseline": paired_successes(ok, ok0),
                     "per_episode": [{"name": n, "success": bool(e["success"]), "max_reward": float(e["max_reward"]),
                                      "steps": int(e["steps"])} for (n, _), e in zip(starts, r["per_episode"])]})
    out = {"configs": str(args.configs), "copies": args.copies, "seed": args.seed, "max_steps": args.max_steps,
           "rows": rows}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    short = [Path(r["policy"]).name + (" (baseline)" if i == 0 else "") for i, r in enumerate(rows)]
    print(f"| configuration ({args.copies} jittered copies each) | " + " | ".join(short) + " |")
    print("|---" * (len(rows) + 1) + "|")
    for n in names:
        print(f"| {n} | " + " | ".join(f"{r['per_configuration'][n]}/{args.copies}" for r in rows) + " |")
    print("| **solved** | " + " | ".join(f"**{r['successes']}/{r['episodes']}**, {r['mean_score']:.3f}" for r in rows) + " |")
    if len(rows) > 1:
        print("| paired with the baseline: both / this only / baseline only, p | - | " + " | ".join(
            f"{r['paired_with_baseline']['both']} / {r['paired_with_baseline']['first_only']} / "
            f"{r['paired_with_baseline']['second_only']}, {r['paired_with_baseline']['p']:.3g}" for r in rows[1:]) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
