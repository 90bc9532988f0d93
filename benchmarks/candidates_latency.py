"""Benchmark: milliseconds per planning call of a state policy that samples N candidate
plans and runs the one nearest the goal (``--candidates N``), against one plan (N = 1,
the baseline) in the same run.

    python benchmarks/candidates_latency.py [--checkpoint fixtures/policy/ours.pt]
        [--candidates 1,8,16] [--inference-steps 8,4] [--threads 1,2] [--calls 200] [--temperature T] [--json]

Every N plans from the same observation windows, interleaved (each window planned by every
N in turn): the first ``--calls`` planning windows (T_s observations each) of the held-out
demonstrations, in file order, through
:class:`policy.diffusion.runtime.DiffusionPolicy` with its traced U-Net, as the closed loop
calls it. ``--inference-steps`` times every N at each of the listed DDIM step counts as well
(default: the checkpoint's own only), and ``--threads`` at each listed torch thread count
(default 1, the closed loop's; the count is set before every call, so the rows stay
interleaved); the baseline is the first row, one plan at the first step count and thread
count. Prints the median and p95 per row; the issue's budget is 50 ms per planning call.
Run it on a quiet machine: a second CPU-bound process roughly doubles the figures.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

BUDGET_MS = 50.0


def planning_windows(demos: Path, T_s: int, count: int) -> list[np.ndarray]:
    """The first ``count`` windows (T_s, 30) of the demonstrations' observations, sim units."""
    from policy.pushl.demos import read_demos

    out: list[np.ndarray] = []
    for d in read_demos(demos)[0]:
        obs = np.concatenate([d["keypoints"], d["agent_pos"]], axis=1)
        for t in range(T_s - 1, len(obs)):
            out.append(obs[t - T_s + 1 : t + 1])
            if len(out) == count:
                return out
    return out


def _positive_ints(text: str) -> list[int] | None:
    """A comma list of integers >= 1 ("1,8,16" -> [1, 8, 16]); None if it is empty or holds anything else."""
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        return None
    return values if values and min(values) >= 1 else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, default=ROOT / "fixtures/policy/ours.pt")
    ap.add_argument("--demos", type=Path, default=ROOT / "fixtures/demos/pushl_expert_heldout_12.hdf5")
    ap.add_argument("--candidates", default="1,8,16", help="comma list of N (1 = the baseline; default 1,8,16)")
    ap.add_argument("--inference-steps", default=None,
                    help="comma list of DDIM step counts, each timed with every N (default: the checkpoint's)")
    ap.add_argument("--threads", default="1",
                    help="comma list of torch thread counts, each timed with every N and step count (default 1)")
    ap.add_argument("--calls", type=int, default=200, help="planning calls per N (default 200)")
    ap.add_argument("--temperature", type=float, default=None, help="sampling temperature (default: the checkpoint's)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    ns = _positive_ints(args.candidates)
    steps: list[int | None] | None = [None] if args.inference_steps is None else _positive_ints(args.inference_steps)
    threads = _positive_ints(args.threads)
    for flag, value, parsed in (("--candidates", args.candidates, ns), ("--inference-steps", args.inference_steps, steps),
                                ("--threads", args.threads, threads)):
        if parsed is None:
            print(f"candidates_latency: error: {flag} {value!r}: expected a comma list of integers >= 1",
                  file=sys.stderr)
            return 2
    if args.calls < 1:
        print(f"candidates_latency: error: --calls {args.calls}: expected an integer >= 1", file=sys.stderr)
        return 2
    for p in (args.checkpoint, args.demos):
        if not p.is_file():
            print(f"candidates_latency: error: {p}: no such file", file=sys.stderr)
            return 2
    import torch

    from policy.diffusion.runtime import load_policy_from_checkpoint
    from s2r.core.errors import S2RError

    policies, combos = [], [(n, k, t) for t in threads for k in steps for n in ns]
    for n, k, _ in combos:
        sampling = {"candidates": n, **({} if args.temperature is None else {"temperature": args.temperature}),
                    **({} if k is None else {"num_steps": k})}
        try:
            policies.append(load_policy_from_checkpoint(args.checkpoint, diffusion=sampling))
        except S2RError as exc:
            print(f"candidates_latency: error: {args.checkpoint}: {exc}", file=sys.stderr)
            return 2
    windows = planning_windows(args.demos, policies[0].cfg.T_s, args.calls)
    for (_, _, t), pol in zip(combos, policies):  # warm-up
        torch.set_num_threads(t)
        for w in windows[:5]:
            pol.plan(w)
    ms: list[list[float]] = [[] for _ in combos]
    for w in windows:  # interleaved, so a change of the machine's speed hits every N alike
        for k, pol in enumerate(policies):
            torch.set_num_threads(combos[k][2])
            t0 = time.perf_counter()
            pol.plan(w)
            ms[k].append((time.perf_counter() - t0) * 1000.0)
    rows = [{"candidates": n, "inference_steps": pol.cfg.diffusion.num_inference_steps, "threads": t, "calls": len(m),
             "ms_median": float(np.median(m)), "ms_p95": float(np.percentile(m, 95)),
             "x_baseline": float(np.median(m) / np.median(ms[0]))} for (n, _, t), pol, m in zip(combos, policies, ms)]
    out = {"checkpoint": str(args.checkpoint), "machine": platform.processor() or platform.machine(),
           "budget_ms": BUDGET_MS, "rows": rows}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{args.checkpoint}: ms per planning call (budget {BUDGET_MS:g} ms)")
        print("| candidates | DDIM steps | torch threads | median | p95 | median / first row |")
        print("|---|---|---|---|---|---|")
        for i, r in enumerate(rows):
            tag = " (baseline)" if i == 0 else ""
            print(f"| {r['candidates']}{tag} | {r['inference_steps']} | {r['threads']} | {r['ms_median']:.1f} | "
                  f"{r['ms_p95']:.1f} | {r['x_baseline']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
