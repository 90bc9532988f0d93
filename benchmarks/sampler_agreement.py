"""Benchmark: how far each sampler's executed pusher targets lie from a many-step reference
sampler's, planned from the same observations with the same initial noise, and what a
planning call costs; the checkpoint's own sampling is the baseline row, in the same run.

    python benchmarks/sampler_agreement.py [--checkpoint fixtures/policy/ours.pt]
        [--rows ddim:8,ddim:6,dpmpp2m:6] [--reference ddim:64] [--windows 150] [--every 12] [--json]

The windows (T_s observations each) are taken every ``--every`` steps of the held-out
demonstrations. Each window is planned by every row with the policy's generator re-seeded to
the window's index, so a deterministic sampler (DDIM with eta 0, DPM-Solver++(2M)) starts
from the same x_T in every row and the rows differ only by how they solve the same
probability-flow ODE; the reference, with many steps, stands in for its exact solution. The
candidates are ranked as the closed loop ranks them (the best of the checkpoint's N), so a
row can also differ by picking another candidate. Reported per row: the distance (sim units)
between its first executed target and the reference's (median, p90), the mean over the T_a
executed targets, the share of windows whose first target lies within 1 unit of the
reference's, and the median milliseconds per planning call (one torch thread; run it on a
quiet machine for the times). Open loop only: judge a sampler by closed-loop rollouts
(``s2r policy eval --sampler S --inference-steps K``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from candidates_latency import add_planning_source_args, planning_windows  # noqa: E402


def parse_rows(text: str, samplers: tuple[str, ...]) -> list[tuple[str, int]] | None:
    """``"ddim:8,dpmpp2m:6"`` -> [("ddim", 8), ("dpmpp2m", 6)]; None if empty or malformed."""
    out: list[tuple[str, int]] = []
    for tok in (x.strip() for x in text.split(",")):
        if not tok:
            continue
        name, colon, steps = tok.partition(":")
        if not colon or name not in samplers or not steps.isdigit() or int(steps) < 1:
            return None
        out.append((name, int(steps)))
    return out or None


def plan_all(policy: Any, windows: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """(W, T_a, 2) executed targets, sim units, and the median ms per call; the generator is
    re-seeded to each window's index before its call."""
    acts, ms = [], []
    for i, w in enumerate(windows):
        policy.generator.manual_seed(i)
        t0 = time.perf_counter()
        acts.append(policy.plan(w))
        ms.append((time.perf_counter() - t0) * 1000.0)
    return np.stack(acts), float(np.median(ms))


def agreement(acts: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """Distances (sim units) of the executed targets (W, T_a, 2) from the reference's."""
    d = np.linalg.norm(acts - ref, axis=-1)
    return {"first_median": float(np.median(d[:, 0])), "first_p90": float(np.percentile(d[:, 0], 90)),
            "all_mean": float(d.mean()), "within_1_unit": float(np.mean(d[:, 0] < 1.0))}


def main(argv: list[str] | None = None) -> int:
    from policy.diffusion.config import SAMPLERS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_planning_source_args(ap)
    ap.add_argument("--rows", default="ddim:6,dpmpp2m:6,dpmpp2m:5",
                    help="comma list of SAMPLER:STEPS compared with the reference (the checkpoint's own "
                         "sampling is always the first row)")
    ap.add_argument("--reference", default="ddim:64", help="SAMPLER:STEPS standing in for the exact ODE (ddim:64)")
    ap.add_argument("--windows", type=int, default=150, help="planning windows (default 150)")
    ap.add_argument("--every", type=int, default=12, help="demonstration steps between windows (default 12)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows, ref = parse_rows(args.rows, SAMPLERS), parse_rows(args.reference, SAMPLERS)
    for flag, value, parsed in (("--rows", args.rows, rows), ("--reference", args.reference, ref)):
        if parsed is None or (flag == "--reference" and len(parsed) != 1):
            print(f"sampler_agreement: error: {flag} {value!r}: expected SAMPLER:STEPS (samplers "
                  f"{', '.join(SAMPLERS)}; steps >= 1){'' if flag == '--reference' else ', comma separated'}",
                  file=sys.stderr)
            return 2
    for flag, v in (("--windows", args.windows), ("--every", args.every)):
        if v < 1:
            print(f"sampler_agreement: error: {flag} {v}: expected an integer >= 1", file=sys.stderr)
            return 2
    for p in (args.checkpoint, args.demos):
        if not p.is_file():
            print(f"sampler_agreement: error: {p}: no such file", file=sys.stderr)
            return 2
    import torch

    from policy.diffusion.runtime import load_policy_from_checkpoint
    from s2r.core.errors import S2RError

    torch.set_num_threads(1)
    try:
        own = load_policy_from_checkpoint(args.checkpoint)
    except S2RError as exc:
        print(f"sampler_agreement: error: {args.checkpoint}: {exc}", file=sys.stderr)
        return 2
    if not own.cfg.uses_states:
        print(f"sampler_agreement: error: {args.checkpoint}: variant {own.cfg.variant} plans actions, not states; "
              "this compares state plans", file=sys.stderr)
        return 2
    d = own.cfg.diffusion
    base = (d.sampler, d.num_inference_steps)
    windows = planning_windows(args.demos, own.cfg.T_s, args.windows, args.every)
    ref_acts, ref_ms = plan_all(load_policy_from_checkpoint(args.checkpoint, sampler=ref[0][0], num_steps=ref[0][1]),
                                windows)
    out: dict[str, Any] = {"checkpoint": str(args.checkpoint), "windows": len(windows),
                           "reference": {"sampler": ref[0][0], "steps": ref[0][1], "ms_median": ref_ms},
                           "candidates": d.num_candidates, "temperature": d.init_noise_temperature, "rows": []}
    for i, (name, steps) in enumerate([base] + [r for r in rows if r != base]):
        pol = own if i == 0 else load_policy_from_checkpoint(args.checkpoint, sampler=name, num_steps=steps)
        acts, ms = plan_all(pol, windows)
        out["rows"].append({"sampler": name, "steps": steps, "baseline": i == 0, "ms_median": ms,
                            **agreement(acts, ref_acts)})
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    r0 = out["reference"]
    print(f"{args.checkpoint}: executed targets against {r0['sampler']} x{r0['steps']} ({r0['ms_median']:.1f} ms a call), "
          f"{len(windows)} windows, best of {d.num_candidates} at temperature {d.init_noise_temperature:g}")
    print("| sampler | steps | first target, median (units) | p90 | all T_a, mean | first within 1 unit | ms a call |")
    print("|---|---|---|---|---|---|---|")
    for r in out["rows"]:
        tag = " (baseline: the checkpoint's)" if r["baseline"] else ""
        print(f"| {r['sampler']}{tag} | {r['steps']} | {r['first_median']:.2f} | {r['first_p90']:.2f} | "
              f"{r['all_mean']:.2f} | {r['within_1_unit']:.2f} | {r['ms_median']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
