"""Diagnostic baselines: can a plain MLP or a nearest neighbour imitate the demonstrations?

    python benchmarks/mlp_baseline.py --demos fixtures/demos/pushl_expert_200.hdf5
        [--model mlp|nn] [--minutes 5] [--seeds 5000-5019] [--heldout fixtures/demos/pushl_expert_heldout_12.hdf5]
        [--windows all|plan-starts] [--workers 2] [--json]

An MLP (3 x 512, SiLU) maps the last two observations (s_{t-1}, s_t: 30 numbers each,
keypoints and pusher, sim units) to the next 4 pusher targets, as offsets from the current
pusher position; trained with Adam on the mean squared error (normalised), one torch
thread, for ``--minutes``. Reported: the first-target error (median, sim units) on the
training windows and on the held-out demonstrations, then the closed loop on ``--seeds``
(4 targets executed per call, T_a = 4, 500 steps). Not a shipped policy: a measure of how
learnable the demonstrations are, beside the same-data diffusion policies. ``--model nn``
replaces the MLP by the nearest training input's targets (normalised inputs, a k-d tree):
it fits the training windows exactly, so its closed loop measures how far the demonstrated
states cover the states the learner reaches. ``--windows plan-starts`` trains on (and
reports the errors of) only the windows whose current step is a plan start (``plan_start``
of the demonstrations file): the steps where the expert planned from the state, so their 4
targets are a function of the state. The held-out errors are reported on both window sets
(the plan-start one where the held-out file records ``plan_start``).
The default
seeds are outside the demonstrations' (1000 upwards) and the test seeds (100000-100049).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

K = 4  # targets per prediction (T_a)


def windows(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(inputs (N, 60), targets (N, 2K), plan starts (N,) bool) from every step of every
    demonstration; the plan-start mask (the steps where the expert planned from the state)
    is None when the file does not record ``/data/demo_<i>/plan_start``."""
    import h5py

    X, Y, P = [], [], []
    with h5py.File(path, "r") as f:
        for name in f["data"]:
            g = f["data"][name]
            P.append(g["plan_start"][()].astype(bool) if "plan_start" in g else None)
            obs = np.concatenate([g["obs/keypoints"][:], g["obs/agent_pos"][:]], axis=1).astype(np.float64)
            act = g["actions"][:].astype(np.float64)
            T = len(act)
            for t in range(T):
                prev = obs[max(t - 1, 0)]
                idx = np.minimum(np.arange(t, t + K), T - 1)
                X.append(np.concatenate([prev, obs[t]]))
                Y.append((act[idx] - obs[t, 28:30]).reshape(-1))
    plan_start = None if any(p is None for p in P) else np.concatenate(P)
    return np.asarray(X), np.asarray(Y), plan_start


class MLPPolicy:
    """Closed-loop wrapper: keeps the previous observation, returns K targets per call."""

    uses_env = False

    def __init__(self, net, stats) -> None:
        self.net, self.stats, self.prev = net, stats, None

    def reset(self) -> None:
        self.prev = None

    def act(self, obs, env=None):
        import torch

        o = np.asarray(obs, dtype=np.float64)
        prev = o if self.prev is None else self.prev
        self.prev = o
        mx, sx, my, sy = self.stats
        x = torch.as_tensor(((np.concatenate([prev, o]) - mx) / sx)[None], dtype=torch.float32)
        with torch.no_grad():
            y = self.net(x).numpy()[0] * sy + my
        return y.reshape(K, 2) + o[28:30]


class NearestNeighbour:
    """The targets of the nearest training input (Euclidean, normalised inputs): a lookup
    table of the demonstrations, the simplest learner that fits them exactly."""

    def __init__(self, xt, yt) -> None:
        from scipy.spatial import cKDTree

        self.tree, self.y = cKDTree(xt.numpy()), yt

    def __call__(self, x):
        return self.y[self.tree.query(x.numpy(), k=1)[1]]

    def eval(self):
        return self


def train_mlp(xt, yt, minutes: float):
    """(net, steps): the 3 x 512 SiLU MLP trained with Adam on the MSE for ``minutes``."""
    import torch
    from tqdm import tqdm

    net = torch.nn.Sequential(torch.nn.Linear(60, 512), torch.nn.SiLU(), torch.nn.Linear(512, 512), torch.nn.SiLU(),
                              torch.nn.Linear(512, 512), torch.nn.SiLU(), torch.nn.Linear(512, 2 * K))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    t0, steps = time.time(), 0
    bar = tqdm(total=int(minutes * 60), desc="mlp train", unit="s", dynamic_ncols=True)
    while time.time() - t0 < minutes * 60:
        idx = torch.randint(0, len(xt), (256,))
        loss = torch.nn.functional.mse_loss(net(xt[idx]), yt[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps += 1
        if steps % 200 == 0:
            bar.n = int(time.time() - t0)
            bar.set_postfix(loss=f"{loss.item():.4f}", steps=steps)
            bar.refresh()
    bar.close()
    return net.eval(), steps


def _episode(args):
    seed, state = args
    import torch

    from policy.pushl.evaluate import run_episode

    torch.set_num_threads(1)
    net, stats = state
    r = run_episode(MLPPolicy(net, stats), seed=seed, max_steps=500)
    return {"seed": seed, "success": r.success, "score": r.max_reward, "left_arena": r.block_left_arena}


def main(argv: list[str] | None = None) -> int:
    import torch
    from tqdm import tqdm

    from policy.pushl.evaluate import parse_seed_range

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos", type=Path, default=ROOT / "fixtures/demos/pushl_expert_200.hdf5")
    ap.add_argument("--heldout", type=Path, default=ROOT / "fixtures/demos/pushl_expert_heldout_12.hdf5")
    ap.add_argument("--model", choices=["mlp", "nn"], default="mlp",
                    help="mlp (trained for --minutes) or nn: the nearest training input's targets (no training)")
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--seeds", default="5000-5019")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--windows", choices=["all", "plan-starts"], default="all",
                    help="train on every demonstration step or only on plan starts (default all)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if not (np.isfinite(args.minutes) and args.minutes > 0) or args.workers < 1:
        print("mlp_baseline: error: --minutes must be > 0 and --workers >= 1", file=sys.stderr)
        return 2
    for p in (args.demos, args.heldout):
        if not p.is_file():
            print(f"mlp_baseline: error: demonstrations {p}: no such file", file=sys.stderr)
            return 2
    seeds = parse_seed_range(args.seeds)
    torch.manual_seed(0)
    torch.set_num_threads(1)
    try:
        X, Y, ps_train = windows(args.demos)
        Xh, Yh, ps_held = windows(args.heldout)
    except (OSError, KeyError) as e:
        print(f"mlp_baseline: error: demonstrations: {e}", file=sys.stderr)
        return 2
    if args.windows == "plan-starts":
        if ps_train is None:
            print(f"mlp_baseline: error: demonstrations {args.demos}: no plan_start (regenerate the file with "
                  f"`s2r pushl demos` to use --windows plan-starts)", file=sys.stderr)
            return 2
        X, Y = X[ps_train], Y[ps_train]
    mx, sx = X.mean(0), X.std(0) + 1e-6
    my, sy = Y.mean(0), Y.std(0) + 1e-6
    xt = torch.as_tensor((X - mx) / sx, dtype=torch.float32)
    yt = torch.as_tensor((Y - my) / sy, dtype=torch.float32)
    steps = 0
    if args.model == "nn":
        net = NearestNeighbour(xt, yt)
    else:
        net, steps = train_mlp(xt, yt, args.minutes)

    def first_err(Xa, Ya):
        with torch.no_grad():
            p = net(torch.as_tensor((Xa - mx) / sx, dtype=torch.float32)).numpy() * sy + my
        return float(np.median(np.linalg.norm(p[:, :2] - Ya[:, :2], axis=1)))

    import multiprocessing as mp

    state = (net, (mx, sx, my, sy))
    with mp.get_context("fork").Pool(args.workers) as pool:
        res = list(tqdm(pool.imap(_episode, [(s, state) for s in seeds]), total=len(seeds), desc=f"{args.model} closed loop",
                        unit="ep", dynamic_ncols=True))
    out = {
        "demos": str(args.demos),
        "windows": args.windows,
        "train_windows": len(X),
        "model": args.model,
        "train_minutes": args.minutes if args.model == "mlp" else 0.0,
        "train_steps": steps,
        "first_target_error_train": first_err(X, Y),
        "first_target_error_heldout": first_err(Xh, Yh),
        "first_target_error_heldout_plan_starts": first_err(Xh[ps_held], Yh[ps_held]) if ps_held is not None else None,
        "seeds": args.seeds,
        "success_rate": float(np.mean([r["success"] for r in res])),
        "mean_score": float(np.mean([r["score"] for r in res])),
        "episodes_block_left_arena": int(sum(r["left_arena"] for r in res)),
    }
    print(json.dumps(out, indent=1) if args.json else
          f"{args.model.upper()} on {args.demos.name}: first-target error {out['first_target_error_train']:.1f} train / "
          f"{out['first_target_error_heldout']:.1f} held-out (sim units); closed loop {out['success_rate']:.2f} "
          f"success, score {out['mean_score']:.3f} on seeds {args.seeds}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
