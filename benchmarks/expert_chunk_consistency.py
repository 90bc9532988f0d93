"""Benchmark: does the state expert's plan agree with itself from one step to the next?

    python benchmarks/expert_chunk_consistency.py [--seeds 2000-2019] [--max-steps 500] [--json]

The shipped state expert (:class:`policy.pushl.expert_state.StateExpert`) plans from the
state and executes up to ``replan_every`` (4) targets before it plans again. A training
window whose labelled step lies inside such a chunk carries the plan made up to 3 steps
earlier. Here the expert is rolled out on ``--seeds`` (validation seeds; never the test
seeds 100000-100049) and, at every step inside a chunk, a second, freshly reset expert
plans from the same exact state (``plan_from``, the env is not stepped); its first target
is compared with the target the rolled-out expert executes there, and its target at the
chunk's end with the buffered one (sim units). The baseline in the same run is the plan
start itself, where the two agree by construction (0).

Also printed: how the chunk starts fall modulo 4 (when plans are shorter than 4 targets
the starts drift off the multiples of 4), and what changed between the executed and the
fresh plan at the large (> 10 units) differences: the phase, the block, the primitive
kind (``S`` straight push with run-in, ``T`` turning push, ``c`` chained from the current
contact).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _kind(log: list) -> tuple:
    """(phase, block, kind) of an expert's last decision log entry ('backoff' when it backed off)."""
    if not log or log[-1][0] == "backoff":
        return ("backoff", None, "backoff")
    e = log[-1]
    return (e[0], e[2], e[3])


def measure(seeds: list[int], max_steps: int = 500) -> dict:
    import numpy as np
    from tqdm import tqdm

    from policy.pushl.env import PushLEnv
    from policy.pushl.expert_state import StateExpert

    first, last, offsets, starts_mod4, changes, successes = [], [], [], Counter(), Counter(), 0
    for seed in tqdm(seeds, desc="chunk consistency", unit="ep", dynamic_ncols=True):
        ex, probe = StateExpert(), StateExpert()
        ex.debug = probe.debug = True
        env = PushLEnv()
        obs, _ = env.reset(seed=seed)
        ex.reset()
        chunk = None
        for t in range(max_steps):
            if not ex.pending:  # the rolled-out expert plans now
                ex.log = []
                a = ex.act(obs, env)
                chunk = _kind(ex.log)
                starts_mod4[t % 4] += 1
            else:
                buffered = [np.asarray(p, dtype=float) for p in ex.pending]
                probe.reset()
                probe.log = []
                fresh = np.asarray(probe.plan_from(env), dtype=float)
                n = min(len(buffered), len(fresh))
                d0 = float(np.linalg.norm(fresh[0] - buffered[0]))
                first.append(d0)
                last.append(float(np.linalg.norm(fresh[n - 1] - buffered[n - 1])))
                offsets.append(t % 4)
                if d0 > 10.0:
                    now = _kind(probe.log)
                    changes["phase"] += now[0] != chunk[0]
                    changes["block"] += now[1] != chunk[1]
                    changes["same kind"] += now[2] == chunk[2]
                    changes[f"{chunk[2]} -> {now[2]}"] += 1
                a = ex.act(obs, env)
            obs, _, success, _, _ = env.step(a)
            if success:
                successes += 1
                break
    f, la = np.array(first), np.array(last)
    top = {k: v for k, v in changes.most_common() if "->" in k}
    return {
        "seeds": f"{seeds[0]}-{seeds[-1]}", "episodes": len(seeds), "successes": successes,
        "in_chunk_steps": int(len(f)),
        "baseline_plan_start_gap": 0.0,
        "first_target_gap_median": float(np.median(f)), "first_target_gap_p90": float(np.percentile(f, 90)),
        "first_target_gap_over_5": float(np.mean(f > 5.0)), "first_target_gap_over_10": float(np.mean(f > 10.0)),
        "chunk_end_gap_median": float(np.median(la)), "chunk_end_gap_p90": float(np.percentile(la, 90)),
        "chunk_starts_mod4": {str(k): int(v) for k, v in sorted(starts_mod4.items())},
        "large_gaps": int(np.sum(f > 10.0)),
        "large_gap_phase_changed": int(changes["phase"]), "large_gap_block_changed": int(changes["block"]),
        "large_gap_same_kind": int(changes["same kind"]),
        "large_gap_kinds": dict(list(top.items())[:8]),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="2000-2019", help="validation seeds A-B (not 100000-100049)")
    ap.add_argument("--max-steps", type=int, default=500)
    ap.add_argument("--json", action="store_true", help="print the metrics as JSON")
    a = ap.parse_args(argv)
    from policy.pushl.evaluate import parse_seed_range, refuse_test_seeds

    from s2r.core.errors import S2RError

    try:
        seeds = refuse_test_seeds(parse_seed_range(a.seeds), "this diagnostic", "validation seeds (e.g. 2000-2019)")
    except S2RError as exc:
        ap.error(f"--seeds {a.seeds}: {exc}")
    if a.max_steps < 1:
        ap.error(f"--max-steps {a.max_steps}: must be >= 1")
    t0 = time.perf_counter()
    res = measure(seeds, a.max_steps)
    res["minutes"] = round((time.perf_counter() - t0) / 60.0, 2)
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"{res['in_chunk_steps']} in-chunk steps on seeds {res['seeds']} ({res['successes']}/{res['episodes']} solved); "
              f"plan start (baseline): 0; fresh plan vs executed, first target: median "
              f"{res['first_target_gap_median']:.1f}, p90 {res['first_target_gap_p90']:.1f} sim units, "
              f"> 10 units at {100 * res['first_target_gap_over_10']:.0f}%; chunk starts mod 4: {res['chunk_starts_mod4']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
