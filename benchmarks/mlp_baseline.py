"""Diagnostic baselines: can a plain MLP or a nearest neighbour imitate the demonstrations?

    python benchmarks/mlp_baseline.py --demos fixtures/demos/pushl_expert_200.hdf5
        [--model mlp|nn] [--minutes 5] [--seeds 5000-5019] [--heldout fixtures/demos/pushl_expert_heldout_12.hdf5]
        [--windows all|plan-starts] [--targets offset|absolute] [--frame world|block] [--tabu M] [--noise SIGMA]
        [--workers 2]
        [--takeover-demos F [--takeover-demos F2 ...] [--takeover-fraction 0.9] [--takeover-limit 85]] [--json]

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
``--takeover-demos`` also runs the takeover check of ``benchmarks/policy_handover.py``
(replay the first fraction of each demonstration, let the learner finish) with the trained
model; on the training file itself it measures whether the fit finishes what it was shown.
``--tabu M`` (lookup only) skips a training window retrieved by one of the last M lookups,
so a state the lookup comes back to cannot repeat for ever (``episodes_stalled`` counts the
failed episodes that ended with the blocks static, :attr:`EpisodeResult.stalled`).
``--noise SIGMA`` adds N(0, SIGMA^2) to every planned target (sim units; drawn per episode
from its seed), so that a near miss is not repeated exactly. ``--json`` also lists every
closed-loop episode (``episodes``: seed, success, score, steps, final coverage, left arena,
stalled).

The closed-loop wrapper plans every 4 steps from the last two observations, as in training.
Until session 11 it returned 4 targets per call, so the loop called it every 4 steps and
it planned from (s_{t-4}, s_t): every closed-loop figure of this script before that
(lever table, sessions 6-10) was measured on inputs the model had not been trained on; the
open-loop errors were not affected.
The default
seeds are outside the demonstrations' (1000 upwards) and the test seeds (100000-100049).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

K = 4  # targets per prediction (T_a)


def windows(path: Path, targets: str = "offset") -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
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
                Y.append((act[idx] - (obs[t, 28:30] if targets == "offset" else 0.0)).reshape(-1))
    plan_start = None if any(p is None for p in P) else np.concatenate(P)
    return np.asarray(X), np.asarray(Y), plan_start


class MLPPolicy:
    """Closed-loop wrapper: one target per call, a new plan of K targets every K calls, from
    the last two observations (s_{t-1}, s_t) as in training.

    The closed loop calls :meth:`act` at every step, so the previous observation is always
    the previous step's. (Before session 11 this wrapper returned its K targets at once, and
    the loop then called it only every K steps: it planned from (s_{t-K}, s_t), inputs
    it was never trained on.)"""

    uses_env = False

    def __init__(self, net, stats, offset: bool = True, tabu: int = 0, noise: float = 0.0, seed: int = 0) -> None:
        self.net, self.stats, self.prev, self.queue = net, stats, None, []
        self.noise, self.rng = float(noise), np.random.default_rng(seed)  # target noise (sim units) and its draws
        self.offset = offset  # targets are offsets from the current pusher (else absolute)
        if tabu and not isinstance(net, NearestNeighbour):
            raise ValueError("tabu: only the lookup (NearestNeighbour) retrieves training windows")
        self.recent: deque[int] = deque(maxlen=int(tabu))  # the last M retrieved windows (none when M = 0)

    def reset(self) -> None:
        self.prev, self.queue = None, []
        self.recent.clear()

    def prime(self, observations) -> None:
        """A takeover: the observations seen before the current one (k, 30), oldest first."""
        self.queue = []
        self.recent.clear()
        self.prev = np.asarray(observations[-1], dtype=np.float64) if len(observations) else None

    def _nearest(self, x: torch.Tensor) -> int:
        """The lookup's training window for the normalised window ``x`` (1, 60). With ``tabu``
        = M > 0, a window retrieved by one of the last M lookups is skipped for the next
        nearest: a memoryless deterministic lookup that comes back to a state retrieves the
        same window and repeats itself for ever (session 17: 23 of its 45 failures on seeds
        5000-5049 ended in such a cycle, 25 with the blocks static)."""
        i = int(self.net.index(x, exclude=set(self.recent))[0])
        self.recent.append(i)
        return i

    def act(self, obs, env=None):
        o = np.asarray(obs, dtype=np.float64)
        prev = o if self.prev is None else self.prev
        self.prev = o
        if not self.queue:
            plan = self._plan(prev, o)
            if self.noise > 0:  # N(0, noise^2) on every target, sim units
                plan = plan + self.rng.normal(0.0, self.noise, size=plan.shape)
            self.queue = list(plan)
        return self.queue.pop(0)

    def _plan(self, prev: np.ndarray, o: np.ndarray) -> np.ndarray:
        """K targets (K, 2), sim units, from the window (s_{t-1}, s_t)."""
        mx, sx, my, sy = self.stats
        x = torch.as_tensor(((np.concatenate([prev, o]) - mx) / sx)[None], dtype=torch.float32)
        if isinstance(self.net, NearestNeighbour):  # retrieve as the block frame does (tabu list included)
            y = np.asarray(self.net.y[self._nearest(x)]) * sy + my
        else:
            with torch.no_grad():
                y = np.asarray(self.net(x))[0] * sy + my
        return y.reshape(K, 2) + (o[28:30] if self.offset else 0.0)


def framed_windows(X: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World windows in the frame of the block nearest the pusher at the current step
    (:mod:`policy.pushl.block_frame`): inputs (N, 60) (s_{t-1}, s_t) and absolute targets
    (N, K, 2), sim units -> (inputs (N, 65): both states in the frame, then the frame's
    features; targets (N, 2 K) in the frame; the frame's block (N,))."""
    from policy.pushl.block_frame import window_to_frame

    S = torch.as_tensor(np.asarray(X, dtype=np.float64).reshape(-1, 2, 30))
    Sf, Af, feats, _, j = window_to_frame(S, torch.as_tensor(np.asarray(A, dtype=np.float64)))
    return (torch.cat([Sf.flatten(1), feats], 1).numpy(), Af.flatten(1).numpy(), j.numpy())


class BlockFramePolicy(MLPPolicy):
    """:class:`MLPPolicy` in the frame of a block (``--frame block``).

    The MLP (``lookup`` None) reads :func:`framed_windows`' inputs and predicts targets in
    the frame of the block nearest the pusher now. The lookup (``lookup`` = (targets in
    each training window's frame (N, 2 K), that frame's block (N,))) finds its neighbour by
    its own metric on the world window and carries the neighbour's targets over from the
    neighbour's block to the same block now: the same push against the block, wherever the
    block lies (the default carries them over as offsets from the pusher)."""

    def __init__(self, net, stats, lookup=None, tabu: int = 0, noise: float = 0.0, seed: int = 0) -> None:
        super().__init__(net, stats, offset=False, tabu=tabu, noise=noise, seed=seed)
        self.lookup = lookup

    def _plan(self, prev: np.ndarray, o: np.ndarray) -> np.ndarray:
        from policy.pushl.block_frame import block_poses, from_frame_points, pusher_frame

        mx, sx, my, sy = self.stats
        window = np.concatenate([prev, o])[None]
        if self.lookup is None:
            inputs, _, _ = framed_windows(window, np.zeros((1, K, 2)))
            x = torch.as_tensor((inputs - mx) / sx, dtype=torch.float32)
            with torch.no_grad():
                y = np.asarray(self.net(x))[0] * sy + my
            pose = pusher_frame(torch.as_tensor(o[None]))[1]
        else:
            i = self._nearest(torch.as_tensor((window - mx) / sx, dtype=torch.float32))
            y, j = self.lookup[0][i], int(self.lookup[1][i])
            pose = block_poses(torch.as_tensor(o[None]))[:, j]
        return from_frame_points(torch.as_tensor(y.reshape(1, K, 2)), pose)[0].numpy()


def pusher_relative(X):
    """Every keypoint minus the pusher, per axis, of both observations in windows (N, 60)
    (sim units; a numpy array or a torch tensor): (N, 56), the previous observation's 28
    then the current one's."""
    parts = [(X[:, o : o + 28].reshape(-1, 14, 2) - X[:, None, o + 28 : o + 30]).reshape(-1, 28) for o in (0, 30)]
    return torch.cat(parts, dim=1) if isinstance(X, torch.Tensor) else np.concatenate(parts, axis=1)


class NearestNeighbour:
    """The targets of the nearest training input (Euclidean, normalised inputs): a lookup
    table of the demonstrations, the simplest learner that fits them exactly.

    With ``relative_weight`` > 0 the metric also holds :func:`pusher_relative` (each entry
    normalised by its training spread, times ``relative_weight``), so that where the pusher
    is against the blocks counts as much as where the blocks are; ``stats`` (the inputs'
    mean and spread, sim units) turn the normalised inputs back for it. Session 15, seeds
    5000-5049: weight 0 scores 0.198, weight 2 0.49."""

    def __init__(self, xt, yt, relative_weight: float = 0.0, stats=None) -> None:
        from scipy.spatial import cKDTree

        if relative_weight > 0 and stats is None:
            raise ValueError("NearestNeighbour: relative_weight needs the inputs' stats (mean, spread)")
        self.w, self.y = float(relative_weight), yt
        self.inputs = RelativeInputs(stats, xt) if self.w > 0 else None
        self.tree = cKDTree(self._features(xt))

    def _features(self, x: torch.Tensor) -> np.ndarray:
        if self.inputs is None:
            return x.numpy()
        with torch.no_grad():
            f = self.inputs(x)
        f[:, 60:] *= self.w
        return f.numpy()

    def index(self, x, exclude: frozenset[int] | set[int] = frozenset()) -> np.ndarray:
        """The nearest training window of each normalised input (B, 60): indices (B,); with
        ``exclude`` (training indices), the nearest one not among them."""
        f = self._features(x)
        if not exclude:
            return self.tree.query(f, k=1)[1]
        k = min(len(exclude) + 1, self.tree.n)
        idx = self.tree.query(f, k=k)[1].reshape(len(f), k)
        return np.array([next((int(i) for i in row if int(i) not in exclude), int(row[0])) for row in idx])

    def __call__(self, x):
        return self.y[self.index(x)]

    def eval(self):
        return self


class RelativeInputs(torch.nn.Module):
    """The input layer of :func:`make_net` with ``relative``: the normalised window (B, 60)
    and :func:`pusher_relative` of it, normalised by its spread over the normalised training
    inputs ``xt`` (B, 116 out); ``stats`` = the inputs' (mean, spread), sim units. A
    module-level class, so the closed loop's worker processes can unpickle it."""

    def __init__(self, stats, xt) -> None:
        super().__init__()
        mx, sx = (torch.as_tensor(np.asarray(v), dtype=torch.float32) for v in stats[:2])
        rel = pusher_relative((xt * sx + mx).numpy())
        for name, v in (("mx", mx), ("sx", sx), ("mr", rel.mean(0)), ("sr", rel.std(0) + 1e-6)):
            self.register_buffer(name, torch.as_tensor(v, dtype=torch.float32))

    def forward(self, x):
        return torch.cat([x, (pusher_relative(x * self.sx + self.mx) - self.mr) / self.sr], dim=1)


def make_net(relative: tuple | None = None, inputs: int = 60):
    """The 3 x 512 SiLU MLP: ``inputs`` numbers ((s_{t-1}, s_t): 60; :func:`framed_windows`:
    65) -> the next K targets (2 K numbers). ``relative`` = (stats, normalised training
    inputs) puts :class:`RelativeInputs` first (60 world inputs -> 116: the keypoints
    relative to the pusher as well)."""

    first = [] if relative is None else [RelativeInputs(*relative)]
    d = inputs if relative is None else 116
    return torch.nn.Sequential(*first, torch.nn.Linear(d, 512), torch.nn.SiLU(), torch.nn.Linear(512, 512),
                               torch.nn.SiLU(), torch.nn.Linear(512, 512), torch.nn.SiLU(), torch.nn.Linear(512, 2 * K))


def fit(net, xt, yt, minutes: float, xe=None, ye=None, extra_fraction: float = 0.0, desc: str = "mlp train") -> int:
    """Adam (lr 1e-3, batch 256) on the normalised MSE for ``minutes``; with labels (xe, ye)
    a fraction ``extra_fraction`` of each batch is drawn from them. Returns the steps."""
    from tqdm import tqdm

    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    n_extra = 0 if xe is None or len(xe) == 0 else int(round(256 * extra_fraction))
    t0, steps = time.time(), 0
    bar = tqdm(total=int(minutes * 60), desc=desc, unit="s", dynamic_ncols=True)
    net.train()
    while time.time() - t0 < minutes * 60:
        idx = torch.randint(0, len(xt), (256 - n_extra,))
        x, y = xt[idx], yt[idx]
        if n_extra:
            j = torch.randint(0, len(xe), (n_extra,))
            x, y = torch.cat([x, xe[j]]), torch.cat([y, ye[j]])
        loss = torch.nn.functional.mse_loss(net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps += 1
        if steps % 200 == 0:
            bar.n = int(time.time() - t0)
            bar.set_postfix(loss=f"{loss.item():.4f}", steps=steps)
            bar.refresh()
    bar.close()
    net.eval()
    return steps


def train_mlp(xt, yt, minutes: float, relative: tuple | None = None):
    """(net, steps): :func:`make_net` for the inputs ``xt`` (N, D), trained by :func:`fit` on
    the demonstrations alone."""
    net = make_net(relative, xt.shape[1])
    steps = fit(net, xt, yt, minutes)
    return net, steps


def make_policy(net, stats, offset: bool = True, frame: str = "world", lookup=None, tabu: int = 0,
                noise: float = 0.0, seed: int = 0) -> MLPPolicy:
    """The closed-loop wrapper of a trained net or lookup: :class:`MLPPolicy` in the world
    frame, :class:`BlockFramePolicy` with ``frame = "block"``; ``tabu`` (lookup only): see
    :meth:`MLPPolicy._nearest`; ``noise``: N(0, noise^2) added to every planned target (sim
    units), drawn from a generator seeded with ``seed``."""
    if frame == "block":
        return BlockFramePolicy(net, stats, lookup, tabu, noise, seed)
    return MLPPolicy(net, stats, offset, tabu, noise, seed)


def _episode(args):
    seed, state = args

    from policy.pushl.evaluate import run_episode

    torch.set_num_threads(1)
    r = run_episode(make_policy(*state, seed=seed), seed=seed, max_steps=500)
    return {"seed": seed, "success": r.success, "score": r.max_reward, "left_arena": r.block_left_arena,
            "stalled": r.stalled, "steps": r.steps, "final_coverage": r.final_coverage}


def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    from policy.pushl.evaluate import parse_seed_range

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos", type=Path, default=ROOT / "fixtures/demos/pushl_expert_200.hdf5")
    ap.add_argument("--heldout", type=Path, default=ROOT / "fixtures/demos/pushl_expert_heldout_12.hdf5")
    ap.add_argument("--model", choices=["mlp", "nn"], default="mlp",
                    help="mlp (trained for --minutes) or nn: the nearest training input's targets (no training)")
    ap.add_argument("--relative-weight", type=float, default=0.0,
                    help="nn: weight of the keypoints relative to the pusher in the metric (default 0: the "
                         "normalised inputs alone; 2 is session 15's best); mlp: > 0 adds them as inputs")
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--seeds", default="5000-5019")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--windows", choices=["all", "plan-starts"], default="all",
                    help="train on every demonstration step or only on plan starts (default all)")
    ap.add_argument("--targets", choices=["offset", "absolute"], default="offset",
                    help="regress the 4 targets as offsets from the current pusher (default) or as absolute "
                         "positions (what the diffusion policies predict)")
    ap.add_argument("--frame", choices=["world", "block"], default="world",
                    help="block: the MLP's inputs and targets are in the frame of the block nearest the pusher, and "
                         "the lookup carries its neighbour's targets over in the frame of the neighbour's block "
                         "(default world: as offsets from the pusher, or absolute with --targets absolute)")
    ap.add_argument("--tabu", type=int, default=0, metavar="M",
                    help="nn: a training window retrieved by one of the last M lookups is skipped for the next "
                         "nearest, so that a state the lookup comes back to does not repeat for ever (default 0: "
                         "off; session 17: 8-16)")
    ap.add_argument("--noise", type=float, default=0.0, metavar="SIGMA",
                    help="add N(0, SIGMA^2) to every planned target, sim units, drawn per episode from its seed "
                         "(default 0: deterministic; session 17: 1-3 lifts the --tabu lookup's successes)")
    ap.add_argument("--takeover-demos", type=Path, action="append", default=[],
                    help="also run takeovers (benchmarks/policy_handover.py) from these demonstrations; repeatable")
    ap.add_argument("--takeover-fraction", type=float, default=0.9, help="takeover point, fraction of each (0.9)")
    ap.add_argument("--takeover-limit", type=int, default=85, help="first N takeover demonstrations by seed (85)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if not (np.isfinite(args.minutes) and args.minutes > 0) or args.workers < 1:
        print("mlp_baseline: error: --minutes must be > 0 and --workers >= 1", file=sys.stderr)
        return 2
    if not (np.isfinite(args.relative_weight) and args.relative_weight >= 0):
        print(f"mlp_baseline: error: --relative-weight = {args.relative_weight}: expected a number >= 0",
              file=sys.stderr)
        return 2
    if not (np.isfinite(args.noise) and args.noise >= 0):
        print(f"mlp_baseline: error: --noise = {args.noise}: expected a number >= 0 (sim units)", file=sys.stderr)
        return 2
    if args.tabu < 0 or (args.tabu and args.model != "nn"):
        print(f"mlp_baseline: error: --tabu = {args.tabu}: expected an integer >= 0, with --model nn (the MLP "
              "retrieves no training windows)", file=sys.stderr)
        return 2
    if not 0.0 <= args.takeover_fraction < 1.0 or args.takeover_limit < 1:
        print("mlp_baseline: error: --takeover-fraction must lie in [0, 1) and --takeover-limit be >= 1",
              file=sys.stderr)
        return 2
    for p in (args.demos, args.heldout, *args.takeover_demos):
        if not p.is_file():
            print(f"mlp_baseline: error: demonstrations {p}: no such file", file=sys.stderr)
            return 2
    if args.frame == "block" and args.targets != "offset":
        print("mlp_baseline: error: --frame block puts the targets in the block's frame; leave --targets out",
              file=sys.stderr)
        return 2
    if args.frame == "block" and args.model == "mlp" and args.relative_weight > 0:
        print("mlp_baseline: error: --relative-weight with --model mlp adds world-frame inputs; with --frame block "
              "the MLP's inputs are already relative to the block (leave it out)", file=sys.stderr)
        return 2
    seeds = parse_seed_range(args.seeds)
    torch.manual_seed(0)
    torch.set_num_threads(1)
    try:
        X, Y, ps_train = windows(args.demos, args.targets)
        Xh, Yh, ps_held = windows(args.heldout, args.targets)
    except (OSError, KeyError) as e:
        print(f"mlp_baseline: error: demonstrations: {e}", file=sys.stderr)
        return 2
    if args.windows == "plan-starts":
        if ps_train is None:
            print(f"mlp_baseline: error: demonstrations {args.demos}: no plan_start (regenerate the file with "
                  f"`s2r pushl demos` to use --windows plan-starts)", file=sys.stderr)
            return 2
        X, Y = X[ps_train], Y[ps_train]
    offset = args.targets == "offset"
    lookup = None
    Xin, Yin = X, Y
    if args.frame == "block":
        absolute = Y + (np.tile(X[:, 58:60], K) if offset else 0.0)
        Fx, Fy, Fj = framed_windows(X, absolute.reshape(-1, K, 2))
        if args.model == "mlp":
            Xin, Yin = Fx, Fy
        else:
            lookup = (Fy, Fj)
    mx, sx = Xin.mean(0), Xin.std(0) + 1e-6
    my, sy = Yin.mean(0), Yin.std(0) + 1e-6
    xt = torch.as_tensor((Xin - mx) / sx, dtype=torch.float32)
    yt = torch.as_tensor((Yin - my) / sy, dtype=torch.float32)
    steps = 0
    if args.model == "nn":
        net = NearestNeighbour(xt, yt, args.relative_weight, (mx, sx))
    else:
        net, steps = train_mlp(xt, yt, args.minutes, ((mx, sx), xt) if args.relative_weight > 0 else None)
    state = (net, (mx, sx, my, sy), offset, args.frame, lookup, args.tabu, args.noise)

    def first_err(Xa, Ya):
        """Median first-target error (sim units) at world windows Xa against their targets Ya
        (as :func:`windows` gives them), the block frame's carried back to the world."""
        if args.frame == "world":
            with torch.no_grad():
                p = net(torch.as_tensor((Xa - mx) / sx, dtype=torch.float32)).numpy() * sy + my
            return float(np.median(np.linalg.norm(p[:, :2] - Ya[:, :2], axis=1)))
        from policy.pushl.block_frame import block_poses, from_frame_points, pusher_frame

        cur = torch.as_tensor(Xa[:, 30:60])
        if lookup is None:
            fx = framed_windows(Xa, np.zeros((len(Xa), K, 2)))[0]
            with torch.no_grad():
                p = net(torch.as_tensor((fx - mx) / sx, dtype=torch.float32)).numpy() * sy + my
            pose = pusher_frame(cur)[1]
        else:
            i = net.index(torch.as_tensor((Xa - mx) / sx, dtype=torch.float32))
            p = lookup[0][i]
            pose = block_poses(cur)[torch.arange(len(i)), torch.as_tensor(lookup[1][i])]
        first = from_frame_points(torch.as_tensor(p[:, None, :2], dtype=torch.float64), pose.double())[:, 0].numpy()
        true = Ya[:, :2] + (Xa[:, 58:60] if offset else 0.0)
        return float(np.median(np.linalg.norm(first - true, axis=1)))

    import multiprocessing as mp

    with mp.get_context("fork").Pool(args.workers) as pool:
        res = list(tqdm(pool.imap(_episode, [(s, state) for s in seeds]), total=len(seeds), desc=f"{args.model} closed loop",
                        unit="ep", dynamic_ncols=True))
    takeover = []
    if args.takeover_demos:
        sys.path.append(str(ROOT / "benchmarks"))
        import policy_handover
        from policy.pushl.demos import read_demos

        pol = make_policy(*state)
        for path in args.takeover_demos:
            tdemos = sorted(read_demos(path)[0], key=lambda d: d["seed"])[: args.takeover_limit]
            rows = [{"checkpoint": args.model, **policy_handover.takeover(pol, d, args.takeover_fraction, 500)}
                    for d in tqdm(tdemos, desc=f"{args.model} takeovers", unit="ep", dynamic_ncols=True)]
            row = {"demos": str(path), **policy_handover.summarize(rows)[0]}
            del row["checkpoint"]
            takeover.append(row)
    out = {
        "demos": str(args.demos),
        "windows": args.windows,
        "targets": args.targets,
        "train_windows": len(X),
        "model": args.model,
        "relative_weight": args.relative_weight,
        "frame": args.frame,
        "tabu": args.tabu,
        "noise": args.noise,
        "train_minutes": args.minutes if args.model == "mlp" else 0.0,
        "train_steps": steps,
        "first_target_error_train": first_err(X, Y),
        "first_target_error_heldout": first_err(Xh, Yh),
        "first_target_error_heldout_plan_starts": first_err(Xh[ps_held], Yh[ps_held]) if ps_held is not None else None,
        "seeds": args.seeds,
        "success_rate": float(np.mean([r["success"] for r in res])),
        "mean_score": float(np.mean([r["score"] for r in res])),
        "episodes_block_left_arena": int(sum(r["left_arena"] for r in res)),
        "episodes_stalled": int(sum(r["stalled"] for r in res)),
        "takeover": takeover,
        "episodes": res,
    }
    print(json.dumps(out, indent=1) if args.json else
          f"{args.model.upper()} on {args.demos.name}: first-target error {out['first_target_error_train']:.1f} train / "
          f"{out['first_target_error_heldout']:.1f} held-out (sim units); closed loop {out['success_rate']:.2f} "
          f"success, score {out['mean_score']:.3f} on seeds {args.seeds}")
    if not args.json:
        for t in takeover:
            print(f"takeovers from f = {t['fraction']:g} of {t['demos']}: {t['successes']}/{t['episodes']} finished, "
                  f"score {t['mean_score']:.3f}, {t['ended_below_takeover_coverage']} ended below the takeover "
                  "coverage")
    return 0


if __name__ == "__main__":
    sys.exit(main())
