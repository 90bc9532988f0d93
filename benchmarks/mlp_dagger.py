"""Diagnostic: does on-policy expert data (DAgger) make a plain MLP solve Push-L closed loop?

    python benchmarks/mlp_dagger.py --demos runs/demos_ps/ps_200.hdf5 --out runs/mlp_dagger
        [--model mlp|nn] [--relative-weight 0] [--frame world|block] [--continuation 4] [--tabu 0] [--rounds 3] [--minutes 10] [--round-minutes 6] [--collect-seeds 6000-6039]
        [--collect-steps 300] [--extra-fraction 0.5] [--seeds 5000-5049] [--json]

The learner is ``benchmarks/mlp_baseline.py``'s MLP (3 x 512, (s_{t-1}, s_t) -> the next 4
pusher targets as offsets from the pusher, sim units), the teacher the shipped state
expert, memoryless (it re-plans from the exact state every 4 targets, so a label is a
function of the state). Round 0 trains on every window of ``--demos`` for ``--minutes``.
Each round then

1. rolls the current MLP out on the round's training seeds (``--collect-seeds`` shifted by
   its size per round: round 1 the given range, round 2 the next one...; never the test
   seeds), ``--collect-steps`` steps each, and at every 4th step asks the expert for its
   first 4 targets from an exact replay of the simulator (``policy.pushl.dagger.Labeller``);
2. fine-tunes the MLP from where it was for ``--round-minutes`` on the demonstrations and
   every label collected so far (``--extra-fraction`` of each batch drawn from the labels;
   the normaliser stays the demonstrations');
3. runs it closed loop on the validation seeds ``--seeds`` (500 steps, T_a = 4).

Round 0's closed loop is the behaviour-cloning baseline of the same network.

With ``--model nn`` the learner is ``mlp_baseline.py``'s nearest-neighbour lookup instead:
nothing is trained; each round's lookup table is the demonstrations plus every label so far
(``--minutes``, ``--round-minutes`` and ``--extra-fraction`` do not apply). A lookup
reproduces each label exactly where it was taken, so this asks whether on-policy labels
suffice when the learner's fit is not in the way: does the closed loop climb as the labels
grow? ``--frame block`` carries the lookup's targets over in the frame of the
neighbour's block (``mlp_baseline.py --frame block``). ``--continuation N`` lets the expert
continue for N targets from each labelled state and adds every 4th state of that path as an
entry too (``labels_total`` then counts entries), so a retrieved recovery can go on past its
first 4 targets (session 16: one round lowers the block-frame lookup 0.555 -> 0.537, where
4-target labels lower it to 0.479). One torch
thread, one process: it is meant to run beside a training run on the other core.

Everything a round produces is saved under ``--out`` (``round_<k>.pt``: the network,
normaliser and labels so far; ``rounds.jsonl``: one row per round), and a rerun with the
same ``--out`` continues after the last finished round. Not a shipped policy: a measure of
whether the expert's labels at the learner's own states are learnable and enough, beside
the diffusion policies.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.append(str(ROOT / "benchmarks"))  # after the project: benchmarks/perception.py and policy.py must not shadow packages

from mlp_baseline import K, NearestNeighbour, fit, framed_windows, make_net, make_policy, windows  # noqa: E402


def normalised(XE, YE, stats):
    """The labels so far (XE, YE, sim units) as tensors in the demonstrations' normalisation."""
    import torch

    mx, sx, my, sy = stats
    return (torch.as_tensor((XE - mx) / sx, dtype=torch.float32), torch.as_tensor((YE - my) / sy, dtype=torch.float32))


def lookup(xt, yt, xe, ye, stats, relative_weight: float = 0.0):
    """The nearest-neighbour learner over the demonstrations' normalised windows (xt, yt)
    and the normalised labels so far (xe, ye); ``relative_weight`` as in
    :class:`mlp_baseline.NearestNeighbour`."""
    import torch

    return NearestNeighbour(torch.cat([xt, xe]), torch.cat([yt, ye]), relative_weight, stats[:2])


def block_carry(X, Y, XE, YE) -> tuple[np.ndarray, np.ndarray]:
    """The lookup's table for ``--frame block``: the demonstrations' windows (X, Y) and the
    labels so far (XE, YE) (world inputs, offset targets, sim units) -> (targets in each
    window's block frame (N, 2 K), that frame's block (N,)), demonstrations first."""
    XA = np.concatenate([X, XE])
    absolute = np.concatenate([Y, YE]) + np.tile(XA[:, 58:60], K)
    _, Fy, Fj = framed_windows(XA, absolute.reshape(-1, K, 2))
    return Fy, Fj


def closed_loop(net, stats, seeds, frame: str = "world", carry=None, tabu: int = 0) -> dict:
    from tqdm import tqdm

    from policy.pushl.evaluate import run_episode

    res = [run_episode(make_policy(net, stats, True, frame, carry, tabu), seed=s, max_steps=500)
           for s in tqdm(seeds, desc="closed loop", unit="ep", dynamic_ncols=True)]
    return {"success_rate": float(np.mean([r.success for r in res])),
            "successes": int(sum(r.success for r in res)),
            "mean_score": float(np.mean([r.max_reward for r in res])),
            "episodes_block_left_arena": int(sum(r.block_left_arena for r in res)),
            "episodes_stalled": int(sum(r.stalled for r in res))}


def collect(net, stats, seeds, max_steps: int, frame: str = "world", carry=None, continuation: int = K,
            tabu: int = 0) -> tuple[np.ndarray, np.ndarray, dict]:
    """Roll the learner out on ``seeds``; at every 4th step the expert continues from the
    exact state for ``continuation`` targets (a multiple of 4), and every 4th state of that
    continuation becomes an entry with its next 4 targets (the first is the learner's own
    state; the others are the expert's path back, on which a lookup then finds the rest of
    the recovery). Returns (inputs (n, 60), offset targets (n, 8), counts)."""
    from tqdm import tqdm

    from policy.pushl.dagger import Labeller, check_training_seeds
    from policy.pushl.env import PushLEnv
    from policy.pushl.evaluate import run_episode
    from policy.pushl.policy import load_expert
    from policy.pushl.task import reset_state

    check_training_seeds(seeds)
    lab = Labeller(make_policy(net, stats, True, frame, carry, tabu), load_expert("expert", 4), T_s=2, T_a=K,
                   T_p=continuation + 1)
    X, Y, secs, succ, n_labels = [], [], 0.0, 0, 0
    for s in tqdm(seeds, desc="collect", unit="ep", dynamic_ncols=True):
        init = reset_state(int(s))
        lab.begin(init)
        r = run_episode(lab, PushLEnv(), init_state=init, max_steps=max_steps)
        succ += int(r.success)
        secs += lab.label_seconds
        n_labels += len(lab.windows)
        for w in lab.windows:
            S, A = np.asarray(w["states"], np.float64), np.asarray(w["actions"], np.float64)
            for o in range(1, continuation + 1, K):  # the learner's state, then every 4th of the expert's
                if not w["valid"][o]:
                    break  # the continuation reached success before this step
                idx = np.minimum(np.arange(o, o + K), len(A) - 1)
                X.append(np.concatenate([S[o - 1], S[o]]))
                Y.append((A[idx] - S[o, 28:30]).reshape(-1))
    return np.asarray(X), np.asarray(Y), {"labels": n_labels, "entries": len(X), "label_minutes": secs / 60.0,
                                          "rollout_successes": succ}


def seed_block(spec: str, k: int) -> list[int]:
    """Round k's seeds: the range ``spec`` shifted by (k - 1) times its size."""
    from policy.pushl.evaluate import parse_seed_range

    base = parse_seed_range(spec)
    return [s + (k - 1) * len(base) for s in base]


def main(argv: list[str] | None = None) -> int:
    import torch

    from policy.pushl.evaluate import parse_seed_range
    from s2r.core.errors import S2RError

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos", type=Path, default=ROOT / "fixtures/demos/pushl_expert_200.hdf5")
    ap.add_argument("--out", type=Path, required=True, help="folder for the rounds (a rerun continues)")
    ap.add_argument("--model", choices=["mlp", "nn"], default="mlp",
                    help="the learner: the MLP (trained) or the nearest-neighbour lookup (nothing trained)")
    ap.add_argument("--relative-weight", type=float, default=0.0,
                    help="nn: weight of the keypoints relative to the pusher in the metric (default 0)")
    ap.add_argument("--frame", choices=["world", "block"], default="world",
                    help="nn: carry the neighbour's targets over as offsets from the pusher (world, default) or in "
                         "the frame of the neighbour's block (block; mlp_baseline.py --frame block)")
    ap.add_argument("--continuation", type=int, default=K,
                    help="expert targets per label, a multiple of 4 (default 4: one entry per label); more adds "
                         "every 4th state of the expert's continuation as an entry too")
    ap.add_argument("--tabu", type=int, default=0, metavar="M",
                    help="nn: skip a training window retrieved by one of the last M lookups (mlp_baseline.py --tabu; "
                         "default 0: off), in the rollouts and the closed loop")
    ap.add_argument("--rounds", type=int, default=3, help="DAgger rounds after the behaviour-cloning round 0 (3)")
    ap.add_argument("--minutes", type=float, default=10.0, help="round 0's training minutes (10)")
    ap.add_argument("--round-minutes", type=float, default=6.0, help="fine-tuning minutes per round (6)")
    ap.add_argument("--collect-seeds", default="6000-6039", help="round 1's rollout seeds (6000-6039)")
    ap.add_argument("--collect-steps", type=int, default=300, help="steps per rollout (300)")
    ap.add_argument("--extra-fraction", type=float, default=0.5, help="share of each batch from the labels (0.5)")
    ap.add_argument("--seeds", default="5000-5049", help="validation seeds of the closed loop (5000-5049)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    bad = [f"{n} = {v!r}: expected {e}" for n, v, ok, e in (
        ("--rounds", args.rounds, args.rounds >= 0, "an integer >= 0"),
        ("--minutes", args.minutes, np.isfinite(args.minutes) and args.minutes > 0, "> 0"),
        ("--round-minutes", args.round_minutes, np.isfinite(args.round_minutes) and args.round_minutes > 0, "> 0"),
        ("--collect-steps", args.collect_steps, args.collect_steps >= 4, "an integer >= 4"),
        ("--extra-fraction", args.extra_fraction, 0.0 <= args.extra_fraction < 1.0, "a number in [0, 1)"),
        ("--relative-weight", args.relative_weight, np.isfinite(args.relative_weight) and args.relative_weight >= 0,
         "a number >= 0"),
        ("--relative-weight", args.relative_weight, args.relative_weight == 0 or args.model == "nn",
         "0 with --model mlp (the metric weight of the lookup, --model nn)"),
        ("--frame", args.frame, args.frame == "world" or args.model == "nn", "world with --model mlp"),
        ("--tabu", args.tabu, args.tabu >= 0 and (args.tabu == 0 or args.model == "nn"),
         "an integer >= 0, and 0 with --model mlp"),
        ("--continuation", args.continuation, args.continuation >= K and args.continuation % K == 0,
         f"a multiple of {K} >= {K}"),
    ) if not ok]
    if bad:
        print(f"mlp_dagger: error: {bad[0]}", file=sys.stderr)
        return 2
    if not args.demos.is_file():
        print(f"mlp_dagger: error: demonstrations {args.demos}: no such file", file=sys.stderr)
        return 2
    try:
        seeds = parse_seed_range(args.seeds)
        for k in range(1, args.rounds + 1):
            from policy.pushl.dagger import check_training_seeds

            check_training_seeds(seed_block(args.collect_seeds, k))
        args.out.mkdir(parents=True, exist_ok=True)
    except (S2RError, OSError, ValueError) as e:
        print(f"mlp_dagger: error: {e}", file=sys.stderr)
        return 2
    torch.manual_seed(0)
    torch.set_num_threads(1)
    X, Y, _ = windows(args.demos, "offset")
    mx, sx = X.mean(0), X.std(0) + 1e-6
    my, sy = Y.mean(0), Y.std(0) + 1e-6
    stats = (mx, sx, my, sy)
    xt = torch.as_tensor((X - mx) / sx, dtype=torch.float32)
    yt = torch.as_tensor((Y - my) / sy, dtype=torch.float32)
    rows_path = args.out / "rounds.jsonl"
    rows = [json.loads(line) for line in rows_path.read_text().splitlines()] if rows_path.is_file() else []
    nn = args.model == "nn"
    flags = (args.model, args.relative_weight if nn else None, args.frame, args.continuation, args.tabu)
    if rows and (rows[0].get("model", "mlp"), rows[0].get("relative_weight"), rows[0].get("frame", "world"),
                 rows[0].get("continuation", K), rows[0].get("tabu", 0)) != flags:
        print(f"mlp_dagger: error: {rows_path} holds rounds of --model {rows[0].get('model', 'mlp')} "
              f"(relative weight {rows[0].get('relative_weight')}, frame {rows[0].get('frame', 'world')}, "
              f"continuation {rows[0].get('continuation', K)}, tabu {rows[0].get('tabu', 0)}), not of these flags: "
              "use another --out", file=sys.stderr)
        return 2
    carry = None
    net, XE, YE = make_net(), np.zeros((0, 60)), np.zeros((0, 2 * K))
    if rows:  # continue after the last finished round
        saved = torch.load(args.out / f"round_{rows[-1]['round']}.pt", weights_only=False)
        XE, YE = saved["labels_x"], saved["labels_y"]
        if nn:
            net = lookup(xt, yt, *normalised(XE, YE, stats), stats, args.relative_weight)
            carry = block_carry(X, Y, XE, YE) if args.frame == "block" else None
        else:
            net.load_state_dict(saved["net"])
            net.eval()
        print(f"mlp_dagger: continuing after round {rows[-1]['round']} ({len(XE)} labels)", file=sys.stderr)
    for k in range(len(rows), args.rounds + 1):
        row: dict = {"round": k, "model": args.model, "relative_weight": args.relative_weight if nn else None,
                     "frame": args.frame, "continuation": args.continuation, "tabu": args.tabu,
                     "demos": str(args.demos),
                     "demo_windows": len(X)}
        if k > 0:
            cs = seed_block(args.collect_seeds, k)
            xk, yk, counts = collect(net, stats, cs, args.collect_steps, args.frame, carry, args.continuation,
                                     args.tabu)
            XE, YE = np.concatenate([XE, xk]), np.concatenate([YE, yk])
            row.update({"collect_seeds": f"{cs[0]}-{cs[-1]}", **counts, "labels_total": len(XE)})
        if nn:
            net = lookup(xt, yt, *normalised(XE, YE, stats), stats, args.relative_weight)
            carry = block_carry(X, Y, XE, YE) if args.frame == "block" else None
        elif k == 0:
            row["train_steps"] = fit(net, xt, yt, args.minutes, desc="round 0 train")
            row["train_minutes"] = args.minutes
        else:
            xe, ye = normalised(XE, YE, stats)
            row["train_steps"] = fit(net, xt, yt, args.round_minutes, xe, ye, args.extra_fraction,
                                     desc=f"round {k} fine-tune")
            row["train_minutes"] = args.round_minutes
        row.update({"seeds": args.seeds, **closed_loop(net, stats, seeds, args.frame, carry, args.tabu)})
        save_round(args.out, k, None if nn else net, stats, XE, YE)
        rows.append(row)
        report(rows_path, row, len(seeds), len(XE), args.json)
    return 0


def save_round(out: Path, k: int, net, stats, XE, YE) -> None:
    """``round_<k>.pt`` (the network unless a lookup, the normaliser, the labels so far), atomically."""
    import torch

    tmp = out / f".round_{k}.pt.tmp"
    torch.save({"net": None if net is None else net.state_dict(), "stats": stats, "labels_x": XE, "labels_y": YE}, tmp)
    os.replace(tmp, out / f"round_{k}.pt")


def report(rows_path: Path, row: dict, n_seeds: int, n_labels: int, as_json: bool) -> None:
    with rows_path.open("a") as f:
        f.write(json.dumps(row) + "\n")
    print(json.dumps(row) if as_json else
          f"round {row['round']}: {row['successes']}/{n_seeds} solved, score {row['mean_score']:.3f}, "
          f"{row['episodes_block_left_arena']} left the arena; labels so far {n_labels}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
