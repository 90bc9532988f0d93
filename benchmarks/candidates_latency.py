"""Benchmark: milliseconds per planning call of a state policy that samples N candidate
plans and runs the one nearest the goal (``--candidates N``), against one plan (N = 1,
the baseline) in the same run.

    python benchmarks/candidates_latency.py [--checkpoint fixtures/policy/ours.pt]
        [--candidates 1,8,16,8/4] [--cut-after S] [--inference-steps 8,4] [--samplers ddim,dpmpp2m]
        [--threads 1,2] [--precisions fp32,bf16] [--calls 200] [--temperature T] [--json]

Every N plans from the same observation windows, interleaved (each window planned by every
N in turn): the first ``--calls`` planning windows (T_s observations each) of the held-out
demonstrations, in file order, through
:class:`policy.diffusion.runtime.DiffusionPolicy` with its traced U-Net, as the closed loop
calls it. ``--inference-steps`` times every N at each of the listed denoising step counts as
well (default: the checkpoint's own only), ``--samplers`` with each listed sampler (default:
the checkpoint's), and ``--threads`` at each listed torch thread count
(default 1, the closed loop's; the count is set before every call, so the rows stay
interleaved); the baseline is the first row, one plan at the first step count, sampler and
thread count. ``--precisions`` times every row at each listed U-Net precision as well
(:attr:`policy.diffusion.config.DiffusionConfig.precision`; default: the checkpoint's).
``N/K`` samples N plans and cuts them to the K nearest the goal after ``--cut-after``
denoising steps (:attr:`policy.diffusion.config.DiffusionConfig.candidates_kept`; default: the
checkpoint's step); a plain N denoises all N to the end. Prints the median and p95 per row;
the issue's budget is 50 ms per planning call.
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


def planning_windows(demos: Path, T_s: int, count: int, every: int = 1) -> list[np.ndarray]:
    """The first ``count`` windows (T_s, 30) of the demonstrations' observations, sim units,
    one every ``every`` steps of each demonstration (in file order)."""
    from policy.pushl.demos import read_demos

    out: list[np.ndarray] = []
    for d in read_demos(demos)[0]:
        obs = np.concatenate([d["keypoints"], d["agent_pos"]], axis=1)
        for t in range(T_s - 1, len(obs), every):
            out.append(obs[t - T_s + 1 : t + 1])
            if len(out) == count:
                return out
    return out


def positive_ints(text: str) -> list[int] | None:
    """A comma list of integers >= 1 ("1,8,16" -> [1, 8, 16]); None if it is empty or holds anything else."""
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        return None
    return values if values and min(values) >= 1 else None


def _choices(text: str | None, allowed: tuple[str, ...]) -> list[str | None] | None:
    """A comma list of names from ``allowed`` (None: ``[None]``, the checkpoint's own); None if
    it is empty or names anything else."""
    if text is None:
        return [None]
    names = [x.strip() for x in text.split(",") if x.strip()]
    return names if names and all(x in allowed for x in names) else None


def _candidate_specs(text: str) -> list[tuple[int, int]] | None:
    """A comma list of N or N/K ("1,8,8/4" -> [(1, 0), (8, 0), (8, 4)]: N plans sampled, K
    denoised to the end, 0 = all), 1 <= K <= N; None if it is empty or holds anything else."""
    out: list[tuple[int, int]] = []
    for tok in (x.strip() for x in text.split(",")):
        if not tok:
            continue
        n_text, slash, k_text = tok.partition("/")
        n, k = positive_ints(n_text), positive_ints(k_text) if slash else [0]
        if n is None or k is None or len(n) != 1 or len(k) != 1 or k[0] > n[0]:
            return None
        out.append((n[0], k[0]))
    return out or None


def add_planning_source_args(ap: argparse.ArgumentParser) -> None:
    """``--checkpoint`` (default the shipped ``ours.pt``) and ``--demos`` (default the 12
    held-out demonstrations, whose observation windows the planning calls are made from)."""
    ap.add_argument("--checkpoint", type=Path, default=ROOT / "fixtures/policy/ours.pt")
    ap.add_argument("--demos", type=Path, default=ROOT / "fixtures/demos/pushl_expert_heldout_12.hdf5",
                    help="demonstrations whose observation windows are planned from (default: the 12 held-out ones)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_planning_source_args(ap)
    ap.add_argument("--candidates", default="1,8,16",
                    help="comma list of N, or N/K for N plans cut to K after --cut-after steps "
                         "(1 = the baseline; default 1,8,16)")
    ap.add_argument("--cut-after", type=int, default=None,
                    help="denoising steps before an N/K row's cut (default: the checkpoint's)")
    ap.add_argument("--inference-steps", default=None,
                    help="comma list of denoising step counts, each timed with every N (default: the checkpoint's)")
    ap.add_argument("--samplers", default=None,
                    help="comma list of samplers (ddim, ddpm, dpmpp2m), each timed with every N and step count "
                         "(default: the checkpoint's)")
    ap.add_argument("--threads", default="1",
                    help="comma list of torch thread counts, each timed with every N and step count (default 1)")
    ap.add_argument("--precisions", default=None,
                    help="comma list of U-Net precisions (fp32, bf16), each timed with every row (default: the checkpoint's)")
    ap.add_argument("--calls", type=int, default=200, help="planning calls per N (default 200)")
    ap.add_argument("--temperature", type=float, default=None, help="sampling temperature (default: the checkpoint's)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    ns = _candidate_specs(args.candidates)
    steps: list[int | None] | None = [None] if args.inference_steps is None else positive_ints(args.inference_steps)
    threads = positive_ints(args.threads)
    for flag, value, parsed in (("--candidates", args.candidates, ns), ("--inference-steps", args.inference_steps, steps),
                                ("--threads", args.threads, threads)):
        if parsed is None:
            what = "N or N/K with 1 <= K <= N" if flag == "--candidates" else "integers >= 1"
            print(f"candidates_latency: error: {flag} {value!r}: expected a comma list of {what}", file=sys.stderr)
            return 2
    from policy.diffusion.config import PRECISIONS, SAMPLERS

    samplers, precisions = _choices(args.samplers, SAMPLERS), _choices(args.precisions, PRECISIONS)
    for flag, value, parsed, allowed in (("--samplers", args.samplers, samplers, SAMPLERS),
                                         ("--precisions", args.precisions, precisions, PRECISIONS)):
        if parsed is None:
            print(f"candidates_latency: error: {flag} {value!r}: expected a comma list of {', '.join(allowed)}",
                  file=sys.stderr)
            return 2
    assert samplers is not None and precisions is not None
    if args.cut_after is not None and args.cut_after < 1:
        print(f"candidates_latency: error: --cut-after {args.cut_after}: expected an integer >= 1", file=sys.stderr)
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

    policies, combos = [], [(n, k, t, smp, prc) for prc in precisions for t in threads for smp in samplers
                            for k in steps for n in ns]
    for (n, kept), k, _, smp, prc in combos:
        sampling = {"candidates": n, "kept": kept, **({} if args.temperature is None else {"temperature": args.temperature}),
                    **({} if k is None else {"num_steps": k}), **({} if smp is None else {"sampler": smp}),
                    **({} if args.cut_after is None else {"cut_after": args.cut_after}),
                    **({} if prc is None else {"precision": prc})}
        try:
            policies.append(load_policy_from_checkpoint(args.checkpoint, diffusion=sampling))
        except S2RError as exc:
            print(f"candidates_latency: error: {args.checkpoint}: {exc}", file=sys.stderr)
            return 2
    windows = planning_windows(args.demos, policies[0].cfg.T_s, args.calls)
    for (_, _, t, _, _), pol in zip(combos, policies):  # warm-up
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
    rows = [{"candidates": n, "kept": pol.cfg.diffusion.kept_candidates,
             "cut_after": pol.cfg.diffusion.cut_after_steps if pol.cfg.diffusion.kept_candidates < n else None,
             "inference_steps": pol.cfg.diffusion.num_inference_steps, "sampler": pol.cfg.diffusion.sampler,
             "threads": t, "precision": pol.cfg.diffusion.precision, "calls": len(m),
             "ms_median": float(np.median(m)), "ms_p95": float(np.percentile(m, 95)),
             "x_baseline": float(np.median(m) / np.median(ms[0]))} for ((n, _), _, t, _, _), pol, m in zip(combos, policies, ms)]
    out = {"checkpoint": str(args.checkpoint), "machine": platform.processor() or platform.machine(),
           "budget_ms": BUDGET_MS, "rows": rows}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{args.checkpoint}: ms per planning call (budget {BUDGET_MS:g} ms)")
        print("| candidates | denoised to the end | sampler | steps | torch threads | precision | median | p95 | "
              "median / first row |")
        print("|---|---|---|---|---|---|---|---|---|")
        for i, r in enumerate(rows):
            tag = " (baseline)" if i == 0 else ""
            cut = "all" if r["cut_after"] is None else f"{r['kept']} after {r['cut_after']} steps"
            print(f"| {r['candidates']}{tag} | {cut} | {r['sampler']} | {r['inference_steps']} | {r['threads']} | "
                  f"{r['precision']} | {r['ms_median']:.1f} | "
                  f"{r['ms_p95']:.1f} | {r['x_baseline']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
