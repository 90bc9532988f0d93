"""How smooth is the expert's label in the state? (a learnability diagnostic for issue #15)

    python benchmarks/expert_smoothness.py [--demos fixtures/demos/pushl_expert_200.hdf5]
        [--collected runs/dagger/r1.hdf5] [--states 150] [--nudge 1.0] [--workers 2] [--json]

A policy that sees only states can imitate a label only where the label is (close to) a
continuous function of the state. At ``--states`` states drawn (seeded) from the
demonstrations (the expert's own states) and, with ``--collected``, from a DAgger file (a
learned policy's states), the state expert plans from the exact state and from the state
with the pusher nudged by ``--nudge`` sim units in each of 4 directions (+u, -u, +v, -v; the
same velocity, the blocks untouched). Reported per source: the median and p90 of the
largest change of the first target over the 4 nudges, and the share of states where a
nudge moves it by more than 10 sim units (about one control step of a push, 11 units):
those are the states where the label jumps between primitives, which a regression
averages and a diffusion model splits between modes. Units: sim units.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

NUDGES = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
JUMP = 10.0  # sim units: a label change larger than this is a jump between primitives


def demo_snapshots(path: Path, n: int, seed: int) -> list[tuple]:
    """``n`` simulator snapshots at seeded random steps of the demonstrations (replayed)."""
    import h5py

    from policy.pushl.env import PushLEnv

    rng = np.random.default_rng(seed)
    with h5py.File(path, "r") as f:
        names = sorted(f["data"].keys(), key=lambda s: int(s.split("_")[1]))
        picks = rng.choice(len(names), size=n, replace=True)
        out = []
        for i in picks:
            g = f["data"][names[i]]
            acts = g["actions"][:]
            t = int(rng.integers(0, len(acts)))
            env = PushLEnv.replayed(np.asarray(g.attrs["init_state"], dtype=float), acts[:t])
            out.append(env.save())
    return out


def collected_snapshots(path: Path, n: int, seed: int) -> list[tuple]:
    """``n`` simulator snapshots at seeded random labelled steps of a DAgger file (replayed)."""
    import h5py

    from policy.pushl.env import PushLEnv

    rng = np.random.default_rng(seed)
    with h5py.File(path, "r") as f:
        w = f["dagger/windows"]
        ep, step = w["episode"][:], w["step"][:]
        r = f["dagger/rollouts"]
        init, acts, ends = r["init_state"][:], r["actions"][:], r["episode_ends"][:]
    starts = np.concatenate([[0], ends[:-1]])
    out = []
    for k in rng.choice(len(ep), size=n, replace=True):
        e, t = int(ep[k]), int(step[k])
        env = PushLEnv.replayed(init[e], acts[starts[e]: starts[e] + t])
        out.append(env.save())
    return out


def _jumps(snap: tuple, nudge: float) -> float:
    """Largest first-target change (sim units) over the 4 pusher nudges of ``snap``."""
    from policy.pushl.env import PushLEnv
    from policy.pushl.expert_state import StateExpert

    env = PushLEnv()
    env.reset(seed=0)
    ex = StateExpert()

    def first(s: tuple) -> np.ndarray:
        env.restore(s, fresh=True)
        ex.reset()
        return np.asarray(ex.plan_from(env)[0], dtype=float)

    base = first(snap)
    worst = 0.0
    for d in NUDGES * nudge:
        s = list(snap)
        s[12] += d[0]
        s[13] += d[1]
        worst = max(worst, float(np.linalg.norm(first(tuple(s)) - base)))
    return worst


def _job(args: tuple) -> float:
    return _jumps(*args)


def main(argv: list[str] | None = None) -> int:
    import multiprocessing as mp

    from tqdm import tqdm

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos", type=Path, default=ROOT / "fixtures/demos/pushl_expert_200.hdf5")
    ap.add_argument("--collected", type=Path, default=None, help="a `s2r policy collect` file (a policy's states)")
    ap.add_argument("--states", type=int, default=150)
    ap.add_argument("--nudge", type=float, default=1.0, help="pusher nudge (sim units)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if not (1 <= args.states <= 100000) or not (0 < args.nudge < 50) or args.workers < 1:
        print("expert_smoothness: error: --states in [1, 100000], --nudge in (0, 50), --workers >= 1", file=sys.stderr)
        return 2
    for p in [args.demos] + ([args.collected] if args.collected else []):
        if not p.is_file():
            print(f"expert_smoothness: error: {p}: no such file", file=sys.stderr)
            return 2
    sources = {"demonstrations": demo_snapshots(args.demos, args.states, args.seed)}
    if args.collected:
        sources["policy states"] = collected_snapshots(args.collected, args.states, args.seed)
    rows = {}
    with mp.get_context("fork").Pool(args.workers) as pool:
        for name, snaps in sources.items():
            j = np.array(list(tqdm(pool.imap(_job, [(s, args.nudge) for s in snaps]), total=len(snaps),
                                   desc=f"expert smoothness ({name})", unit="state", dynamic_ncols=True)))
            rows[name] = {"states": len(j), "median": float(np.median(j)), "p90": float(np.percentile(j, 90)),
                          "share_over_10": float(np.mean(j > JUMP))}
    out = {"nudge": args.nudge, "jump_threshold": JUMP, "rows": rows}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"first-target change under a {args.nudge:g}-unit pusher nudge (worst of 4), sim units")
        print("| states | n | median | p90 | share > 10 |")
        print("|---|---|---|---|---|")
        for k, r in rows.items():
            print(f"| {k} | {r['states']} | {r['median']:.1f} | {r['p90']:.1f} | {r['share_over_10']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
