"""Benchmark: open-loop accuracy of diffusion-policy plans against demonstrations.

From each demonstration step ``t`` (every ``--every`` steps) the policy plans from the
demonstration's own observations ``s_{t-T_s+1..t}`` (the first repeated at the start, as
at run time), and its ``T_a`` actions are compared with the demonstration's actions
``a_t .. a_{t+T_a-1}`` (Euclidean error, sim units = mm by default). State variants also
report the error of their predicted pusher positions ``s_{t+1..t+T_a}`` and of their
predicted keypoints at ``t + T_a``. A block-frame checkpoint plans in its own frame and is
judged in the world frame (:meth:`DiffusionPolicyModel.plan_world`). One sampled plan per
window by default (the fit); ``--candidates N`` judges the checkpoint's ranked pick of N
plans (state variants), the closed loop's choice.

Reference rows measured in the same run (no learning; they bound what an error means):
``hold`` (every action = the current pusher position: the "do nothing" controller) and
``repeat-last`` (every action = the demonstration's previous action: uses information the
policies are not given, a lower bound for a smooth expert).

    python benchmarks/policy_open_loop.py CKPT [CKPT ...] [--demos FILE] [--episodes N]
        [--every 4] [--sampler ddim] [--num-steps 8] [--temperature 0.5] [--readout R]
        [--candidates 1] [--json]

The default demonstrations are held out: ``fixtures/demos/pushl_expert_heldout_12.hdf5``
(the expert's first 12 successes from seed 200000, 12 of 17 tried; made with
``s2r pushl demos --episodes 12 --seed-start 200000 --workers 1``), so this measures
generalisation; ``--demos fixtures/demos/pushl_expert_200.hdf5`` (the training file)
measures the fit. One torch thread, batched planning (256 windows per call).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402


def _windows(states: np.ndarray, ends: np.ndarray, T_s: int, T_a: int, every: int, episodes: int | None):
    """(obs windows (W, T_s, S), index of t in the concatenated arrays (W,), its episode's first index (W,))."""
    starts = np.concatenate([[0], ends[:-1]])
    n_ep = len(ends) if episodes is None else min(episodes, len(ends))
    obs, idx, first = [], [], []
    for s0, e0 in zip(starts[:n_ep], ends[:n_ep]):
        for t in range(int(s0), int(e0) - T_a + 1, every):
            hist = [max(t - k, int(s0)) for k in range(T_s - 1, -1, -1)]
            obs.append(states[hist])
            idx.append(t)
            first.append(int(s0))
    return np.asarray(obs, dtype=np.float32), np.asarray(idx), np.asarray(first)


def _summary(err: np.ndarray) -> dict[str, Any]:
    """err (W, T_a) -> median and p90 per executed action index (1-based)."""
    return {
        "median": [float(v) for v in np.median(err, axis=0)],
        "p90": [float(v) for v in np.percentile(err, 90, axis=0)],
    }


def reference_rows(states: np.ndarray, actions: np.ndarray, idx: np.ndarray, starts_of: np.ndarray,
                   T_a: int, pusher_index: int) -> dict[str, dict[str, Any]]:
    """The two no-learning references on the same windows."""
    fut = idx[:, None] + np.arange(T_a)[None]
    target = actions[fut]
    hold = np.repeat(states[idx, pusher_index : pusher_index + 2][:, None], T_a, axis=1)
    prev = actions[np.maximum(idx - 1, starts_of)]
    last = np.repeat(prev[:, None], T_a, axis=1)
    return {
        "hold": {"actions": _summary(np.linalg.norm(hold - target, axis=-1))},
        "repeat-last": {"actions": _summary(np.linalg.norm(last - target, axis=-1))},
    }


def evaluate_checkpoint(path: str, data: dict[str, Any], states: np.ndarray, actions: np.ndarray, obs: np.ndarray,
                        idx: np.ndarray, readout: str | None, sample_kw: dict[str, Any], batch: int = 256,
                        seed: int = 0, candidates: int = 1, episode_ends: np.ndarray | None = None) -> dict[str, Any]:
    """Plan from every window of ``obs`` with the loaded checkpoint ``data`` (read from
    ``path``), in the world frame whatever the checkpoint's frame; errors against the
    demonstration (sim units). ``candidates`` = 1: one sampled plan per window (the fit);
    n > 1 (state variants): the checkpoint's ranked pick of n, as the closed loop plans."""
    import torch

    from policy.diffusion.runtime import model_from_checkpoint

    model, sn, an = model_from_checkpoint(data, diffusion={"candidates": candidates})
    cfg = model.cfg
    gen = torch.Generator().manual_seed(seed)
    acts, pushers, kps = [], [], []
    first = cfg.T_s - 1
    t0 = time.perf_counter()
    with torch.inference_mode():
        for b in range(0, len(obs), batch):
            window = torch.as_tensor(obs[b : b + batch])
            if candidates > 1:
                acts.append(model.plan_actions(window, sn, an, gen, readout, **sample_kw).numpy())
                continue
            out = model.plan_world(window, sn, an, gen, readout, with_states=True, **sample_kw)
            acts.append(out["actions"].numpy())
            if "states" in out:  # the same samples' predicted pusher and keypoints
                st = out["states"].numpy()
                pushers.append(st[:, first + 1 : first + 1 + cfg.T_a, cfg.pusher_index : cfg.pusher_index + 2])
                kps.append(st[:, first + cfg.T_a, : cfg.pusher_index])
    wall = time.perf_counter() - t0
    T_a = cfg.T_a
    fut = idx[:, None] + np.arange(T_a)[None]
    row: dict[str, Any] = {
        "checkpoint": str(path),
        "variant": cfg.variant,
        "readout": readout or model.default_readout,
        "train_steps": int(data.get("step", 0)),
        "train_min": float(data.get("train_seconds", 0.0)) / 60.0,
        "actions": _summary(np.linalg.norm(np.concatenate(acts) - actions[fut], axis=-1)),
        "plan_s": wall,
    }
    if pushers:
        ends = np.asarray(episode_ends if episode_ends is not None else [len(states)])
        own = idx + T_a < ends[np.searchsorted(ends, idx, side="right")]  # t + T_a inside t's episode
        p = np.concatenate(pushers)[own]
        f = fut[own]
        row["state_windows"] = int(own.sum())
        row["pusher"] = _summary(np.linalg.norm(p - states[f + 1][..., cfg.pusher_index : cfg.pusher_index + 2], axis=-1))
        k = np.concatenate(kps)[own].reshape(int(own.sum()), -1, 2)
        true_k = states[idx[own] + T_a][:, : cfg.pusher_index].reshape(int(own.sum()), -1, 2)
        row["keypoints_at_T_a_median"] = float(np.median(np.linalg.norm(k - true_k, axis=-1)))
    return row


def main(argv: list[str] | None = None) -> int:
    import torch

    from policy.diffusion.dataset import load_demonstrations
    from s2r.commands._util import print_json
    from s2r.core.errors import S2RError

    from policy.diffusion.config import SAMPLERS

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+", help="policy checkpoints (.pt)")
    ap.add_argument("--demos", default=str(ROOT / "fixtures/demos/pushl_expert_heldout_12.hdf5"),
                    help="demonstrations HDF5 (default: the 12 held-out expert demonstrations)")
    ap.add_argument("--episodes", type=int, default=None, help="first N demonstrations (default all)")
    ap.add_argument("--every", type=int, default=4, help="plan every N demonstration steps (default 4 = T_a)")
    ap.add_argument("--sampler", choices=list(SAMPLERS), default=None)
    ap.add_argument("--num-steps", type=int, default=None)
    ap.add_argument("--temperature", type=float, default=None)
    ap.add_argument("--readout", choices=["inverse", "pusher", "action"], default=None)
    ap.add_argument("--candidates", type=int, default=1,
                    help="plans sampled per window: 1 (default) measures the fit; N > 1 compares the checkpoint's "
                         "ranked pick of N (state variants), as the closed loop plans")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        demos = load_demonstrations(args.demos)
        if args.every < 1:
            raise S2RError(f"--every must be >= 1, got {args.every}")
        if args.candidates < 1:
            raise S2RError(f"--candidates must be >= 1, got {args.candidates}")
        from policy.diffusion.checkpoint import load_checkpoint
        from policy.diffusion.config import policy_config_from_dict

        loaded = [load_checkpoint(c) for c in args.checkpoints]
        cfgs = [policy_config_from_dict(d["policy_config"]) for d in loaded]
        for c, cfg in zip(args.checkpoints, cfgs):
            if args.candidates > 1 and not cfg.uses_states:
                raise S2RError(f"checkpoint {c}: --candidates {args.candidates} needs a state variant "
                               f"(ours, ours-no-inv) to rank by; {cfg.variant} plans actions only")
            if (cfg.T_s, cfg.T_a) != (cfgs[0].T_s, cfgs[0].T_a):
                raise S2RError(f"checkpoint {c}: T_s = {cfg.T_s}, T_a = {cfg.T_a}; the first checkpoint has "
                               f"{cfgs[0].T_s}, {cfgs[0].T_a} (one run compares plans of one shape)")
    except S2RError as exc:
        print(f"policy_open_loop: error: {exc}", file=sys.stderr)
        return 2
    cfg0 = cfgs[0]
    obs, idx, starts_of = _windows(demos.states, demos.episode_ends, cfg0.T_s, cfg0.T_a, args.every, args.episodes)
    sample_kw = {"sampler": args.sampler, "num_steps": args.num_steps, "temperature": args.temperature}
    result: dict[str, Any] = {
        "demos": str(args.demos),
        "windows": int(len(idx)),
        "sample": {k: v for k, v in sample_kw.items() if v is not None},
        "candidates": int(args.candidates),
        "references": reference_rows(demos.states, demos.actions, idx, starts_of, cfg0.T_a, cfg0.pusher_index),
        "policies": [],
    }
    for c, data in zip(args.checkpoints, loaded):
        row = evaluate_checkpoint(c, data, demos.states, demos.actions, obs, idx, args.readout, sample_kw,
                                  candidates=args.candidates, episode_ends=demos.episode_ends)
        result["policies"].append(row)
        if not args.json:
            print(f"  {c}: done in {row['plan_s']:.1f} s", file=sys.stderr)
    if args.json:
        print_json(result)
        return 0
    fmt = lambda v: " / ".join(f"{x:.1f}" for x in v)  # noqa: E731
    print(f"# Open-loop plans vs {args.demos}: {len(idx)} windows, sampler {result['sample'] or 'checkpoint default'}")
    print("| row | steps | action error median (1..T_a) | p90 | pusher median | keypoints @T_a |")
    print("|---|---|---|---|---|---|")
    for name, r in result["references"].items():
        print(f"| {name} (reference) | - | {fmt(r['actions']['median'])} | {fmt(r['actions']['p90'])} | - | - |")
    for r in result["policies"]:
        pm = fmt(r["pusher"]["median"]) if "pusher" in r else "-"
        kp = f"{r['keypoints_at_T_a_median']:.1f}" if "keypoints_at_T_a_median" in r else "-"
        print(f"| {Path(r['checkpoint']).name} {r['variant']}[{r['readout']}] | {r['train_steps']} | "
              f"{fmt(r['actions']['median'])} | {fmt(r['actions']['p90'])} | {pm} | {kp} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
