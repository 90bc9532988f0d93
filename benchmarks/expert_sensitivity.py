"""Diagnosis: how smooth a function of the state is the state expert's plan?

    python benchmarks/expert_sensitivity.py [--demos fixtures/demos/pushl_expert_plan_starts_100.hdf5]
        [--states 200] [--eps 0,0.5,1,2] [--repeats 2] [--checkpoint C] [--split-eps 1] [--json]

A learner imitates the expert by interpolating between the states it was shown, so what it
can learn depends on how much the expert's plan changes between nearby states, not only on
whether the plan is a function of the state (``expert_consistency.py``). At ``--states``
plan-start states of the demonstrations (4 random ones per demonstration, the same picks in
every run), the exact simulator state is reached by replaying the demonstration, and a
freshly reset :class:`policy.pushl.expert_state.StateExpert` plans from it. Then the state
is nudged ``--repeats`` times per size eps (sim units): each block's position and the pusher's
by N(0, eps^2) per axis, each block's angle by N(0, (eps / 50)^2) rad (the turn that moves a
point 50 units from the block's origin by eps); velocities are kept. Reported per eps: the
change of the first planned target and the largest change among the first 4 (sim units),
the share of states where some change exceeds 5 and 20 units, and which decision changed
(the phase, the plan = tiling and order, the pushed block, the push kind; "same decision"
when only the targets of the same kind of push moved).

The baseline is eps = 0 (the state restored from a snapshot instead of replayed): it must
change nothing. With ``--checkpoint`` the policy also plans once from each state's two
demonstration observations, and its target errors against the demonstration are reported
separately for the states where the expert is stable (largest change under 5 units at
``--split-eps``) and where it is not: if the policy is as wrong where the expert is stable,
its error is not the expert's sensitivity.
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

#: targets compared per plan (T_a of the shipped policies)
K = 4
#: a change above this (sim units) counts the state as sensitive
SENSITIVE = 5.0


def nudged(snap: tuple, eps: float, rng: np.random.Generator) -> tuple:
    """A :meth:`PushLEnv.save` snapshot nudged by one draw of
    :func:`policy.pushl.expert_smoothed.nudge_offsets` (size eps); velocities unchanged."""
    from policy.pushl.expert_smoothed import nudge_offsets, nudge_snapshot

    return nudge_snapshot(snap, nudge_offsets(eps, rng)[0])


def plan_with_decision(expert: Any, env: Any) -> tuple[np.ndarray, tuple]:
    """(the first K targets (n, 2) of a fresh plan from ``env``'s state, the decision:
    (phase, (swapped, first block), pushed block, push kind, relaxed, escape), or
    ("backoff",) when no push was chosen)."""
    expert.reset()
    expert.log = []
    targets = np.asarray(expert.plan_from(env), dtype=float)[:K]
    if not expert.log or expert.log[-1][0] == "backoff":
        return targets, ("backoff",)
    e = expert.log[-1]
    return targets, (e[0], e[1], e[2], e[3], e[7], e[8])


def changed_decision(a: tuple, b: tuple) -> str:
    """The first decision that differs between two :func:`plan_with_decision` decisions."""
    if a == b:
        return "same decision"
    if len(a) == 1 or len(b) == 1:
        return "backoff"
    for name, i in (("phase", 0), ("plan", 1), ("block", 2), ("kind", 3)):
        if a[i] != b[i]:
            return name
    return "relaxed/escape"


def plan_change(P: np.ndarray, Q: np.ndarray) -> tuple[float, float]:
    """(first-target change, largest change of the first min(len) targets), sim units."""
    m = min(len(P), len(Q))
    d = np.linalg.norm(P[:m] - Q[:m], axis=1)
    return float(d[0]), float(d.max())


def measure(demos: list[dict[str, Any]], states: int, eps_list: list[float], repeats: int,
            seed: int = 0, progress: bool = True, expert: str = "expert") -> list[dict[str, Any]]:
    """Per state: the demonstration seed, step, observations (2, 30) and next K actions,
    and per eps the changes and decisions of each repeat. ``expert``: an expert spec of
    :func:`policy.pushl.policy.load_expert` based on the state expert ("expert",
    "expert-smoothed", with or without ``:FIELD=VALUE`` overrides)."""
    from tqdm import tqdm

    from policy.pushl.env import PushLEnv
    from policy.pushl.policy import load_expert

    sys.path.append(str(ROOT / "benchmarks"))
    from policy_handover import observations

    ex = load_expert(expert)
    ex.debug = True
    rng = np.random.default_rng(seed)
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=states, desc="expert sensitivity", unit="state", dynamic_ncols=True, disable=not progress)
    for d in demos:
        if len(rows) >= states:
            break
        if "plan_start" not in d:
            from s2r.core.errors import S2RError

            raise S2RError(f"demonstration seed {d['seed']}: no plan_start "
                           "(regenerate the file with `s2r pushl demos`)")
        obs, acts = observations(d), np.asarray(d["actions"], dtype=float)
        T = len(acts)
        ps = np.flatnonzero(d["plan_start"])
        ps = ps[(ps >= 1) & (ps <= T - K)]
        for k in sorted(rng.choice(ps, min(4, len(ps)), replace=False).tolist()) if len(ps) else []:
            if len(rows) >= states:
                break
            env = PushLEnv.replayed(d["init_state"], acts[:k])
            snap = env.save()
            P, dec = plan_with_decision(ex, env)
            row = {"seed": int(d["seed"]), "step": int(k), "obs": obs[[k - 1, k]], "actions": acts[k : k + K],
                   "decision": dec, "phase": int(dec[0] if len(dec) > 1 else ex.phase), "margin": placement_margin(ex, env.block_poses()),
                   "by_eps": {}}
            for eps in eps_list:
                out = []
                for _ in range(repeats):
                    e2 = PushLEnv()
                    e2.reset(state=d["init_state"])
                    e2.restore(nudged(snap, eps, rng), fresh=True)
                    Q, dec2 = plan_with_decision(ex, e2)
                    first, worst = plan_change(P, Q)
                    out.append({"first": first, "max": worst, "changed": changed_decision(dec, dec2)})
                row["by_eps"][eps] = out
            rows.append(row)
            bar.update(1)
    bar.close()
    return rows


def placement_margin(expert: Any, poses: np.ndarray) -> float:
    """How far (sim units) the first block of ``expert``'s plan for ``poses`` lies inside the
    tolerance that keeps phase 2 (``place_slack`` x the placing tolerance; negative:
    outside): the smaller of the position margin and the angle margin times
    :data:`policy.pushl.expert_smoothed.ANGLE_ARM` (the units a nudge of that size moves)."""
    from policy.pushl.expert_smoothed import ANGLE_ARM

    cfg = expert.cfg
    ef, af = expert.first_block_error(poses, expert.choose_plan(poses))
    slack = max(1.0, float(getattr(cfg, "place_slack", 1.0)))
    return min(slack * cfg.place_pos_tol - ef, (slack * cfg.place_ang_tol - af) * ANGLE_ARM)


def placement_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """At the states planned in phase 2 or 3: how many, the median :func:`placement_margin`
    (sim units) and the share within 1 unit of the boundary that sends them back to phase 1."""
    m = np.array([r["margin"] for r in rows if r["phase"] >= 2])
    return {"states_phase_2_3": int(len(m)),
            "margin_median": float(np.median(m)) if len(m) else None,
            "within_1_unit": float(np.mean(np.abs(m) < 1.0)) if len(m) else None}


def worst_changes(rows: list[dict[str, Any]], eps: float) -> np.ndarray:
    """Per state (S,): the largest change of its first K targets over its nudges of size eps."""
    return np.array([max(r["max"] for r in row["by_eps"][eps]) for row in rows])


def summarize(rows: list[dict[str, Any]], eps_list: list[float]) -> list[dict[str, Any]]:
    """Per eps: medians / p90 of the changes, sensitive shares and decision counts."""
    out = []
    for eps in eps_list:
        reps = [r for row in rows for r in row["by_eps"][eps]]
        first = np.array([r["first"] for r in reps])
        worst = worst_changes(rows, eps)
        counts: dict[str, int] = {}
        for r in reps:
            counts[r["changed"]] = counts.get(r["changed"], 0) + 1
        out.append({
            "eps": eps, "states": len(rows), "nudges": len(reps),
            "first_change_median": float(np.median(first)), "first_change_p90": float(np.percentile(first, 90)),
            "max_change_median": float(np.median(worst)),
            "states_over_5": float(np.mean(worst > SENSITIVE)), "states_over_20": float(np.mean(worst > 20.0)),
            "changed_decision": dict(sorted(counts.items())),
        })
    return out


def policy_split(checkpoint: str, rows: list[dict[str, Any]], split_eps: float) -> dict[str, Any]:
    """The policy's open-loop target errors (median per target, sim units) at the states
    where the expert is stable at ``split_eps`` and where it is sensitive, beside hold."""
    from policy.diffusion.runtime import load_policy_from_checkpoint

    sys.path.append(str(ROOT / "benchmarks"))
    from policy_handover import plan_windows

    pol = load_policy_from_checkpoint(checkpoint)
    W = np.array([r["obs"][-pol.cfg.T_s:] for r in rows], dtype=np.float32)
    A = np.array([r["actions"] for r in rows])
    n = min(pol.cfg.T_a, K)
    acts = plan_windows(pol, W)[:, :n]
    err = np.linalg.norm(acts - A[:, :n], axis=2)
    hold = np.linalg.norm(W[:, -1, None, -2:] - A[:, :n], axis=2)
    worst = worst_changes(rows, split_eps)
    out: dict[str, Any] = {"checkpoint": checkpoint, "split_eps": split_eps}
    for name, m in (("stable", worst <= SENSITIVE), ("sensitive", worst > SENSITIVE)):
        out[name] = {"states": int(m.sum()),
                     "target_error_median": np.median(err[m], axis=0).tolist() if m.any() else None,
                     "hold_error_median": np.median(hold[m], axis=0).tolist() if m.any() else None}
    return out


def main(argv: list[str] | None = None) -> int:
    from s2r import argtypes as at
    from s2r.core.errors import S2RError

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos", type=Path, default=ROOT / "fixtures/demos/pushl_expert_plan_starts_100.hdf5",
                    help="state-expert demonstrations that record plan_start")
    ap.add_argument("--expert", type=at.expert_spec, default="expert", metavar="NAME[:FIELD=VALUE,...]",
                    help="the state expert (default), expert-smoothed (the medoid of its plans from nudged "
                         "states), either with config overrides (e.g. expert:place_slack=2)")
    ap.add_argument("--states", type=at.int_in(1, 100000, "a number of states"), default=200)
    ap.add_argument("--eps", type=at.float_list(None, "nudge sizes (sim units)"), default=[0.0, 0.5, 1.0, 2.0],
                    help="nudge sizes, sim units, comma list (default 0,0.5,1,2)")
    ap.add_argument("--repeats", type=at.int_in(1, 100, "a number of nudges"), default=2)
    ap.add_argument("--checkpoint", default=None,
                    help="also split this policy's open-loop error by the expert's stability")
    ap.add_argument("--split-eps", type=float, default=1.0,
                    help="the eps (one of --eps) that splits stable / sensitive")
    ap.add_argument("--seed", type=at.seed, default=0, help="state picks and nudges")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args(argv)
    try:
        if any(not (0.0 <= e <= 50.0) for e in args.eps):
            raise S2RError(f"--eps {args.eps}: each nudge must lie in [0, 50] sim units")
        if args.expert.partition(":")[0] == "expert-legacy":
            raise S2RError("--expert expert-legacy: the legacy planner does not plan from the state alone "
                           "(no plan_from); measure expert or expert-smoothed")
        if args.checkpoint is not None and args.split_eps not in args.eps:
            given = ", ".join(f"{e:g}" for e in args.eps)
            raise S2RError(f"--split-eps {args.split_eps:g}: must be one of --eps ({given})")
        if args.checkpoint is not None and not Path(args.checkpoint).is_file():
            raise S2RError(f"checkpoint {args.checkpoint}: no such file")
        from policy.pushl.demos import read_demos

        demos, _ = read_demos(args.demos)
        t0 = time.time()
        rows = measure(demos, args.states, args.eps, args.repeats, seed=args.seed, expert=args.expert)
        split = policy_split(args.checkpoint, rows, args.split_eps) if args.checkpoint else None
    except S2RError as exc:
        print(f"expert_sensitivity: error: {exc}", file=sys.stderr)
        return 2
    summary = summarize(rows, args.eps)
    out = {"expert": args.expert, "demos": str(args.demos), "states": len(rows), "repeats": args.repeats, "minutes": (time.time() - t0) / 60,
           "by_eps": summary, "placement": placement_summary(rows), "policy": split}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(markdown(out))
    return 0


def markdown(result: dict[str, Any]) -> str:
    """The results of :func:`main` (its JSON) as a Markdown table, plus the policy split."""
    lines = [f"| eps (sim units) | first target: median / p90 change | largest of first {K}: median | states > 5 | "
             f"states > 20 | decision changed ({result['repeats']} nudges per state) |", "|---|---|---|---|---|---|"]
    for s in result["by_eps"]:
        lines.append(f"| {s['eps']:g} | {s['first_change_median']:.2f} / {s['first_change_p90']:.2f} | "
                     f"{s['max_change_median']:.2f} | {s['states_over_5']:.0%} | {s['states_over_20']:.0%} | "
                     + ", ".join(f"{k} {v}" for k, v in s["changed_decision"].items()) + " |")
    pl = result.get("placement")
    if pl and pl["states_phase_2_3"]:
        lines.append(f"\nphase 2-3 states: {pl['states_phase_2_3']}; the first block lies a median "
                     f"{pl['margin_median']:.2f} units inside the phase-2 tolerance, "
                     f"{pl['within_1_unit']:.0%} within 1 unit of it")
    split = result.get("policy")
    if split:
        for name in ("stable", "sensitive"):
            g = split[name]
            if g["states"]:
                lines.append(f"\n{split['checkpoint']} where the expert is {name} at eps {split['split_eps']:g} "
                             f"({g['states']} states): target error "
                             f"{' '.join(f'{v:.1f}' for v in g['target_error_median'])} | hold "
                             f"{' '.join(f'{v:.1f}' for v in g['hold_error_median'])}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
