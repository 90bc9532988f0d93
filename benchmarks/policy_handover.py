"""Diagnosis: from how far along a successful demonstration can a policy finish the task?

    python benchmarks/policy_handover.py --checkpoint C [--checkpoint C2 ...] [--expert-noise 0,2,4,8]
        --demos fixtures/demos/pushl_expert_plan_starts_1119_85.hdf5 [--limit 30]
        [--fractions 0,0.5,0.75,0.9] [--max-steps 500] [--workers 2] [--json]

For each demonstration (seed order, the first ``--limit``) and each fraction f, the
expert's own first k = round(f * T) actions are replayed (:meth:`PushLEnv.replayed`: the
exact simulator state, contacts included), then the policy takes over with its history
primed by the demonstration's previous observation, and acts for the rest of the episode
(``--max-steps`` - k steps, the evaluation protocol's 500 in all). Reported per fraction:
the success rate and mean score (the maximum reward after the takeover), the reward at the
takeover, the steps the policy used against the steps the demonstration still needed, the
median distance of the policy's first 8 targets from the demonstration's next 8 (sim units),
and how many episodes ended with less summed coverage than at the takeover (the policy
undid progress). ``--open-loop`` runs no episodes: it plans once at each takeover step from
the demonstration's own observations and prints the median error of each planned target
against the demonstration's, beside ``hold`` (stand still), per fraction (seconds).

``--expert-noise 0,2,4,8`` adds one row per sigma: the state expert itself (memoryless,
re-planned from the true state every 4 targets, as the learners plan) with each plan's
targets shifted by one N(0, sigma^2) offset per axis (:class:`OffsetExpert`). It measures
the precision the task asks of a learner that chooses the expert's pushes: the sigma at
which the expert stops finishing is the plan error a learner must stay under.

The baseline is the demonstration itself: from every takeover state the expert finished
(success 1.0, in the remaining steps shown). A policy that fails from f = 0.9 cannot place
a nearly placed block; one that finishes from 0.75 but not from 0.5 fails earlier, at the
second block. Use demonstrations the checkpoint was not trained on: the default file's
seeds 1119-1222 are outside the 100 plan-start demonstrations (seeds 1000-1118), not outside
the 200 joined ones (seeds 1000-1241; for those, ``--demos
fixtures/demos/pushl_expert_heldout_12.hdf5``, seeds 200001-200013), or the training file
itself to measure the fit.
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

_POLICIES: dict[str, Any] = {}

#: ``--expert-noise`` rows are named ``expert+offset:<sigma>`` in place of a checkpoint path
EXPERT_ROW = "expert+offset:"


class OffsetExpert:
    """The precision a learner needs: the state expert, memoryless and re-planned from the
    true state every T_a = 4 targets as the learners are, with each plan's targets shifted
    by one offset drawn from N(0, sigma^2 I) (sim units; median length 1.18 sigma), so its
    plans are off as a learner's are but its choice of push is the expert's."""

    uses_env = True

    def __init__(self, sigma: float) -> None:
        from policy.pushl.policy import load_expert

        self.sigma, self.expert = float(sigma), load_expert("expert", replan_every=4)
        self.rng, self.offset = np.random.default_rng(0), np.zeros(2)

    def seed_episode(self, seed: int) -> None:
        """Offsets drawn from ``seed`` (the same in every worker)."""
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        self.expert.reset()

    def prime(self, observations: np.ndarray) -> None:
        """No history: the expert plans from the state alone."""

    def act(self, obs: np.ndarray, env: Any) -> np.ndarray:
        target = self.expert.act(obs, env)
        if self.expert.planned:  # a new plan: a new offset
            self.offset = self.rng.normal(size=2) * self.sigma
        return target + self.offset


def takeover_step(T: int, fraction: float) -> int:
    """The number of demonstration actions replayed before the takeover: round(f * T),
    at most T - 1 (the policy always acts at least once from a state short of success)."""
    return int(min(T - 1, max(0, round(fraction * T))))


def takeover_window(obs: np.ndarray, fraction: float, T_s: int, T_a: int, length: int) -> tuple[np.ndarray, int]:
    """(the ``length`` observations (length, 30) from ``k - T_s + 1``, clipped to the
    demonstration as a training window is (:func:`policy.diffusion.dataset.window_indices`),
    the planning step k = round(f T), at most T - T_a) of a demonstration's observations
    ``obs`` (T, 30): the window a policy plans from at the takeover (``length`` = T_s) or
    the whole window it is trained to predict (``length`` = T_p)."""
    from policy.diffusion.dataset import window_indices

    T = len(obs)
    k = min(takeover_step(T, fraction), T - T_a)
    idx, _ = window_indices(np.array([k - T_s + 1]), np.array([0]), np.array([T - 1]), length)
    return obs[idx[0]], k


def observations(demo: dict[str, Any]) -> np.ndarray:
    """A demonstration's observations (T, 30): keypoints then pusher, sim units."""
    return np.concatenate([demo["keypoints"], demo["agent_pos"]], axis=1)


def _policy(path: str, overrides: dict[str, Any]) -> Any:
    from policy.diffusion.runtime import load_policy_from_checkpoint

    key = path + json.dumps(overrides, sort_keys=True)
    if key not in _POLICIES and path.startswith(EXPERT_ROW):
        _POLICIES[key] = OffsetExpert(float(path[len(EXPERT_ROW):]))
    if key not in _POLICIES:
        kw = dict(overrides)
        diffusion = {k: kw.pop(k) for k in ("sampler", "num_steps", "eta", "temperature") if k in kw}
        _POLICIES[key] = load_policy_from_checkpoint(path, **kw, **({"diffusion": diffusion} if diffusion else {}))
    return _POLICIES[key]


def run_takeover(job: tuple) -> dict[str, Any]:
    """One takeover: (checkpoint, demonstration, fraction, max_steps[, sampling overrides])
    -> its result row (overrides: ``sampler``, ``num_steps``, ``eta``, ``temperature``,
    ``readout``, ``action_steps``)."""
    ckpt, demo, fraction, max_steps = job[:4]
    overrides = job[4] if len(job) > 4 else {}
    return {"checkpoint": ckpt, **takeover(_policy(ckpt, overrides), demo, fraction, max_steps)}


def takeover(pol: Any, demo: dict[str, Any], fraction: float, max_steps: int) -> dict[str, Any]:
    """Replay the first round(f T) actions of ``demo``, prime ``pol`` (any policy with
    ``reset`` / ``prime`` / ``act``) with the observations before, let it finish; the row."""
    from policy.pushl.env import PushLEnv
    from policy.pushl.evaluate import continue_episode

    acts = np.asarray(demo["actions"], dtype=float)
    obs = observations(demo)
    T = len(acts)
    k = takeover_step(T, fraction)
    env = PushLEnv.replayed(demo["init_state"], acts[:k])
    pol.reset()
    if hasattr(pol, "seed_episode"):
        pol.seed_episode(int(demo["seed"]))
    pol.prime(obs[:k])  # the observations before the takeover (none at k = 0: an episode's start)
    at = env.evaluate()
    r = continue_episode(pol, env, max_steps=max_steps - k)
    n = min(8, r.steps, T - k)
    target_err = float(np.median(np.linalg.norm(r.actions[:n] - acts[k : k + n], axis=1))) if n else None
    return {"seed": int(demo["seed"]), "fraction": fraction, "k": k,
            "demo_steps_left": T - k, "reward_at_takeover": float(at["reward"]),
            "coverage_at_takeover": float(at["coverage"]), "final_coverage": r.final_coverage,
            "first_targets_error": target_err, "success": r.success, "steps": r.steps,
            "max_reward": r.max_reward, "block_left_arena": r.block_left_arena}


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (checkpoint, fraction): success rate, mean score, reward at the takeover, steps."""
    out = []
    keys = sorted({(r["checkpoint"], r["fraction"]) for r in rows}, key=lambda x: (x[0], x[1]))
    for ck, f in keys:
        g = [r for r in rows if r["checkpoint"] == ck and r["fraction"] == f]
        ok = [r for r in g if r["success"]]
        out.append({
            "checkpoint": ck, "fraction": f, "episodes": len(g), "successes": len(ok),
            "success_rate": len(ok) / len(g), "mean_score": float(np.mean([r["max_reward"] for r in g])),
            "mean_reward_at_takeover": float(np.mean([r["reward_at_takeover"] for r in g])),
            "mean_demo_steps_left": float(np.mean([r["demo_steps_left"] for r in g])),
            "mean_steps_success": float(np.mean([r["steps"] for r in ok])) if ok else None,
            "median_first_targets_error": _median([r["first_targets_error"] for r in g]),
            "ended_below_takeover_coverage": sum(r["final_coverage"] < r["coverage_at_takeover"] - 0.01 for r in g),
            "block_left_arena": sum(r["block_left_arena"] for r in g),
        })
    return out


def open_loop_errors(ckpt: str, demos: list[dict[str, Any]], fraction: float,
                     overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Plan once from each demonstration's own observations at its takeover step (no
    rollout) and compare the policy's T_a targets with the demonstration's next ones.

    Returns the median error (sim units) of each of the T_a targets, and of ``hold`` (every
    target = the pusher's current position) as the reference.
    """
    pol = _policy(ckpt, overrides or {})
    W, A = [], []
    n = pol.cfg.T_a
    for d in demos:
        obs = observations(d)
        T = len(obs)
        if T <= n:
            continue
        # the last T_s observations up to k, the first repeated before the start (as at run time)
        w, k = takeover_window(obs, fraction, pol.cfg.T_s, n, pol.cfg.T_s)
        W.append(w)
        A.append(d["actions"][k : k + n])
    acts = plan_windows(pol, np.array(W))
    A = np.array(A)
    err = np.linalg.norm(acts - A, axis=2)
    hold = np.linalg.norm(np.array(W)[:, -1, None, -2:] - A, axis=2)
    return {"checkpoint": ckpt, "fraction": fraction, "windows": len(W),
            "target_error_median": np.median(err, axis=0).tolist(), "hold_error_median": np.median(hold, axis=0).tolist()}


def plan_windows(pol: Any, windows: np.ndarray) -> np.ndarray:
    """One batched plan of a loaded diffusion policy from observation windows (B, T_s, 30),
    sim units -> its T_a targets (B, T_a, 2), sim units (the policy's read-out and sampling;
    its noise generator restarts from the policy's seed)."""
    import torch

    pol.reset()
    with torch.inference_mode():
        return pol.model.plan_actions(torch.as_tensor(windows, dtype=torch.float32), pol.state_norm, pol.action_norm,
                                      pol.generator, readout=pol.readout, **pol.sample_kw).numpy()


def _median(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.median(vals)) if vals else None


def parse_fractions(text: str) -> list[float]:
    """``"0,0.5,0.9"`` -> [0.0, 0.5, 0.9]; each in [0, 1)."""
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--fractions {text!r}: expected a comma list of numbers in [0, 1)") from None
    if not vals or any(not (0.0 <= v < 1.0) for v in vals):
        raise argparse.ArgumentTypeError(f"--fractions {text!r}: expected a comma list of numbers in [0, 1)")
    return vals


def main(argv: list[str] | None = None) -> int:
    from s2r import argtypes as at

    from policy.diffusion.config import SAMPLERS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", action="append", default=[], help="policy checkpoint (.pt); repeatable")
    ap.add_argument("--expert-noise", type=at.float_list(None, "offsets (sim units)"), default=[],
                    help="also run the state expert (re-planned every 4 targets) with each plan shifted by an "
                         "N(0, sigma^2) offset per axis, one row per sigma (sim units, comma list): the precision "
                         "a learner needs")
    ap.add_argument("--demos", default=str(ROOT / "fixtures/demos/pushl_expert_plan_starts_1119_85.hdf5"),
                    help="successful demonstrations the checkpoints were not trained on")
    ap.add_argument("--limit", type=int, default=30, help="first N demonstrations by seed (default 30)")
    ap.add_argument("--fractions", type=parse_fractions, default=[0.0, 0.5, 0.75, 0.9],
                    help="takeover points, fractions of each demonstration (default 0,0.5,0.75,0.9)")
    ap.add_argument("--max-steps", type=int, default=500, help="steps in all, demonstration's plus policy's (500)")
    ap.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    ap.add_argument("--sampler", choices=list(SAMPLERS), default=None, help="sampling override")
    ap.add_argument("--inference-steps", type=int, default=None, help="denoising steps override")
    ap.add_argument("--eta", type=float, default=None, help="DDIM eta override, in [0, 1]")
    ap.add_argument("--temperature", type=float, default=None, help="initial-noise temperature override, >= 0")
    ap.add_argument("--readout", choices=["inverse", "pusher"], default=None, help="read-out override")
    ap.add_argument("--action-steps", type=int, default=None, help="actions executed per plan override")
    ap.add_argument("--open-loop", action="store_true",
                    help="no rollouts: plan once at each takeover step and print the target errors against the "
                         "demonstration's and against holding still (seconds)")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args(argv)
    from policy.pushl.demos import read_demos
    from s2r.core.errors import S2RError

    if not args.checkpoint and not args.expert_noise:
        print("error: give at least one --checkpoint or --expert-noise", file=sys.stderr)
        return 2
    if any(not 0.0 <= v <= 100.0 for v in args.expert_noise):
        print(f"error: --expert-noise {args.expert_noise}: each sigma must lie in [0, 100] sim units", file=sys.stderr)
        return 2
    if args.open_loop and args.expert_noise:
        print("error: --open-loop compares checkpoints' plans; run --expert-noise without it", file=sys.stderr)
        return 2

    for name, v, lo in (("--limit", args.limit, 1), ("--max-steps", args.max_steps, 1), ("--workers", args.workers, 1)):
        if v < lo:
            print(f"error: {name} {v}: expected an integer >= {lo}", file=sys.stderr)
            return 2
    checks = (("--inference-steps", args.inference_steps, args.inference_steps is None or args.inference_steps >= 1,
               "an integer >= 1"),
              ("--eta", args.eta, args.eta is None or 0.0 <= args.eta <= 1.0, "a number in [0, 1]"),
              ("--temperature", args.temperature, args.temperature is None or 0.0 <= args.temperature < float("inf"),
               "a finite number >= 0"),
              ("--action-steps", args.action_steps, args.action_steps is None or args.action_steps >= 1,
               "an integer >= 1"))
    for name, v, ok, want in checks:
        if not ok:
            print(f"error: {name} {v}: expected {want}", file=sys.stderr)
            return 2
    overrides = {k: v for k, v in (("sampler", args.sampler), ("num_steps", args.inference_steps), ("eta", args.eta),
                                   ("temperature", args.temperature), ("readout", args.readout),
                                   ("action_steps", args.action_steps)) if v is not None}
    for c in args.checkpoint:
        try:
            _policy(c, overrides)  # read and built once here, so a bad file stops before any work
        except S2RError as exc:
            print(f"error: --checkpoint: {exc}", file=sys.stderr)
            return 2
    try:
        demos, _ = read_demos(args.demos)
    except S2RError as exc:
        print(f"error: --demos: {exc}", file=sys.stderr)
        return 2
    demos = sorted(demos, key=lambda d: d["seed"])[: args.limit]
    too_long = [d["seed"] for d in demos if len(d["actions"]) >= args.max_steps]
    if too_long:
        print(f"error: --max-steps {args.max_steps}: demonstrations of seeds {too_long} are that long", file=sys.stderr)
        return 2
    if args.open_loop:
        res = [open_loop_errors(c, demos, f, overrides) for c in args.checkpoint for f in args.fractions]
        if args.json:
            print(json.dumps({"demos": args.demos, "overrides": overrides, "open_loop": res}, indent=1))
        else:
            for r in res:
                print(f"{r['checkpoint']} | f {r['fraction']:.2f} | {r['windows']} windows | target error "
                      + " ".join(f"{e:.1f}" for e in r["target_error_median"]) + " | hold "
                      + " ".join(f"{e:.1f}" for e in r["hold_error_median"]))
        return 0
    rows_of = args.checkpoint + [f"{EXPERT_ROW}{v:g}" for v in args.expert_noise]
    jobs = [(c, d, f, args.max_steps, overrides) for c in rows_of for f in args.fractions for d in demos]
    from tqdm import tqdm

    t0 = time.time()
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), desc="handover", unit="ep", dynamic_ncols=True, file=sys.stderr)
    if args.workers == 1:
        for j in jobs:
            rows.append(run_takeover(j))
            bar.update(1)
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(args.workers) as pool:
            for r in pool.imap_unordered(run_takeover, jobs):
                rows.append(r)
                bar.update(1)
    bar.close()
    table = summarize(rows)
    minutes = (time.time() - t0) / 60
    if args.json:
        print(json.dumps({"demos": args.demos, "episodes_per_fraction": len(demos), "minutes": minutes,
                          "overrides": overrides, "summary": table, "rows": rows}, indent=1))
    else:
        print(f"{len(demos)} demonstrations of {args.demos}; baseline: the demonstration "
              "(success 1.00 from every takeover)" + (f"; sampling overrides {overrides}" if overrides else ""))
        print("checkpoint | fraction | success | score | reward at takeover | demo steps left | "
              "policy steps (successes) | first-8 target error | ended below takeover coverage")
        for t in table:
            st = f"{t['mean_steps_success']:.0f}" if t["mean_steps_success"] is not None else "-"
            te = t["median_first_targets_error"]
            print(f"{t['checkpoint']} | {t['fraction']:.2f} | {t['success_rate']:.2f} | {t['mean_score']:.3f} | "
                  f"{t['mean_reward_at_takeover']:.3f} | {t['mean_demo_steps_left']:.0f} | {st} | "
                  f"{'-' if te is None else f'{te:.1f}'} | {t['ended_below_takeover_coverage']}")
        print(f"({minutes:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
