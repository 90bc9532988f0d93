"""``s2r policy``: train, evaluate, export the Push-L diffusion policies (ours, ours-no-inv, dp)
and collect on-policy expert labels for them (DAgger)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from s2r import argtypes as at
from s2r.commands._util import add_group, print_json

DEFAULT_SEEDS = "100000-100049"


def register(subparsers: Any) -> None:
    _, sub = add_group(subparsers, "policy", "Train / evaluate the state-diffusion policy and its baselines.")

    p = sub.add_parser("train", help="Train one variant on a demonstration file (robomimic HDF5).")
    p.add_argument("--data", required=True, help="demonstrations HDF5 (/data/demo_<i>/obs/{keypoints,agent_pos}, actions)")
    p.add_argument("--variant", required=True, choices=["ours", "ours-no-inv", "dp"])
    p.add_argument("--out", required=True, type=at.output_dir,
                   help="output folder (last.pt, ema_<step>.pt, best.pt, train_log.jsonl)")
    p.add_argument("--steps", type=at.positive_int(), default=None, help="total optimiser steps (default 20000)")
    p.add_argument("--batch", type=at.positive_int(), default=None, help="batch size (default 128)")
    p.add_argument("--resume", action="store_true",
                   help="continue from OUT/last.pt (same --data and --extra-data required)")
    p.add_argument("--extra-data", action="append", default=[], metavar="COLLECTED",
                   help="collected windows (`s2r policy collect`), drawn with the demonstration windows, uniformly "
                        "over all windows; repeatable")
    p.add_argument("--init", default=None, metavar="CKPT",
                   help="fine-tune: a new run in --out starting from CKPT's weights, EMA, normalisers and configs "
                        "(fresh optimiser and schedule over --steps; the network cannot change)")
    p.add_argument("--lr", type=at.positive_float(), default=None, help="peak learning rate (default 1e-3)")
    p.add_argument("--threads", type=at.positive_int(), default=None, help="torch threads (default 1)")
    p.add_argument("--checkpoint-every", type=at.positive_int(), default=None,
                   help="write last.pt every N steps (default 1000)")
    p.add_argument("--eval-every", type=at.nonneg_int(), default=None, help="closed-loop check every N steps (default off)")
    p.add_argument("--eval-episodes", type=at.positive_int(), default=None, help="episodes per periodic check (default 4)")
    p.add_argument("--down-dims", default=None, type=at.int_list(1, None, "channel counts"),
                   help="U-Net channels (default 64,128) (new runs only)")
    p.add_argument("--seed", type=at.seed, default=None, help="training RNG seed (default 0)")
    p.add_argument("--pusher-loss-weight", type=at.positive_float(), default=None,
                   help="weight of the 2 pusher entries in L_pred (state variants; default 1 = plain mean); "
                        "may change on --resume")
    p.add_argument("--augment", choices=["none", "rot180"], default=None,
                   help="rot180: also train on windows turned by pi about the goal rectangle's centre "
                        "(the swapped tiling; windows near a wall are left as they are) (new runs only; default none)")
    p.add_argument("--minutes", type=at.positive_float("minutes"), default=None,
                   help="stop this run after M minutes of wall time (last.pt written; --resume continues)")
    p.set_defaults(func=_train)

    e = sub.add_parser("eval", help="Closed-loop success on Push-L test seeds.")
    e.add_argument("--checkpoint", default=None,
                   help="policy checkpoint (.pt; default: the shipped fixtures/policy/ours.pt, as `s2r run`)")
    e.add_argument("--seeds", default=DEFAULT_SEEDS, help=f"seeds A-B or a comma list (default {DEFAULT_SEEDS})")
    e.add_argument("--episodes", type=at.positive_int(), default=None, help="use only the first N seeds")
    e.add_argument("--max-steps", type=at.positive_int(), default=500, help="step limit per episode (default 500)")
    e.add_argument("--readout", choices=["inverse", "pusher", "action"], default=None,
                   help="action read-out (default: the variant's; 'pusher' on an ours checkpoint = ours-no-inv ablation)")
    e.add_argument("--sampler", choices=["ddim", "ddpm"], default=None)
    e.add_argument("--denoise-steps", type=at.positive_int(), default=None, help="denoising steps (default: checkpoint config)")
    e.add_argument("--temperature", type=at.nonneg_float(), default=None, help="initial-noise temperature")
    e.add_argument("--action-steps", type=at.positive_int(), default=None,
                   help="actions executed per plan (default: the checkpoint's T_a, 4)")
    e.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")
    e.set_defaults(func=_eval)

    c = sub.add_parser("collect", help="Roll a checkpoint out and label its states with the expert (DAgger windows).")
    c.add_argument("--checkpoint", required=True, help="policy checkpoint (.pt) to roll out")
    c.add_argument("--seeds", required=True, type=at.seed_range,
                   help="seeds A-B or a comma list (not the test seeds 100000-100049)")
    c.add_argument("--out", required=True, type=at.output_file((".hdf5", ".h5"), "file"),
                   help="collected windows file (HDF5, the /dagger group; train with --extra-data)")
    c.add_argument("--max-steps", type=at.positive_int(), default=500, help="step limit per rollout (default 500)")
    c.add_argument("--workers", type=at.positive_int(), default=1,
                   help="parallel processes (the file does not depend on it; default 1)")
    c.add_argument("--expert", choices=["expert", "expert-legacy"], default="expert",
                   help="labelling expert (default: the state expert)")
    c.add_argument("--replan-every", type=at.positive_int(), default=4,
                   help="the expert re-plans from the state after this many targets (default 4)")
    c.add_argument("--json", action="store_true", help="print the counts as JSON on stdout")
    c.set_defaults(func=_collect)

    x = sub.add_parser("export", help="Write a slim copy of a checkpoint (EMA weights, config, normalisers).")
    x.add_argument("--checkpoint", required=True)
    x.add_argument("--out", required=True, type=at.output_file((".pt",), "checkpoint"))
    x.set_defaults(func=_export)


def _train(args: argparse.Namespace) -> int:
    from policy.diffusion.config import UNetConfig
    from policy.diffusion.trainer import train

    t_over: dict[str, Any] = {}
    for key, attr in (("lr", "lr"), ("num_threads", "threads"), ("checkpoint_every", "checkpoint_every"),
                      ("eval_every", "eval_every"), ("eval_episodes", "eval_episodes"), ("seed", "seed"),
                      ("augment", "augment")):
        if getattr(args, attr) is not None:
            t_over[key] = getattr(args, attr)
    p_over: dict[str, Any] = {}
    if args.down_dims:
        p_over["unet"] = UNetConfig(down_dims=tuple(args.down_dims))
    if args.pusher_loss_weight is not None:
        p_over["pusher_loss_weight"] = args.pusher_loss_weight
    tr = train(args.data, args.variant, args.out, steps=args.steps, batch_size=args.batch, resume=args.resume,
               policy_overrides=p_over, train_overrides=t_over, max_minutes=args.minutes,
               extra_data=args.extra_data, init=args.init)
    print(f"trained {args.variant}: {tr.step} steps, {tr.train_seconds / 60:.1f} min; checkpoint {tr.out_dir / 'last.pt'}",
          file=sys.stderr)
    return 0


def _eval(args: argparse.Namespace) -> int:
    from pathlib import Path

    from policy.diffusion.evaluation import evaluate_with_latency
    from policy.diffusion.runtime import load_policy_from_checkpoint
    from policy.pushl.evaluate import parse_seed_range

    from s2r.defaults import FIXTURES

    seeds = parse_seed_range(args.seeds)
    if args.episodes is not None:
        seeds = seeds[: args.episodes]
    if args.checkpoint is None:
        args.checkpoint = str(FIXTURES / "policy" / "ours.pt")  # the shipped default, as `s2r run`
    pol = load_policy_from_checkpoint(args.checkpoint, readout=args.readout, sampler=args.sampler,
                                      num_steps=args.denoise_steps, temperature=args.temperature,
                                      action_steps=args.action_steps)
    res = evaluate_with_latency(pol, seeds, max_steps=args.max_steps, progress=True)
    res["checkpoint"] = str(Path(args.checkpoint))
    res["variant"] = pol.cfg.variant
    res["readout"] = args.readout or pol.model.default_readout
    res["action_steps"] = pol.cfg.T_a
    if args.json:
        print_json(res)
    else:
        print(f"{pol.name}: success {res['success_rate']:.3f} ({res['episodes']} episodes), "
              f"score {res['mean_score']:.3f}, inference {res['inference_ms_median']:.1f} ms median "
              f"({res['inference_ms_p95']:.1f} ms p95)")
    return 0


def _collect(args: argparse.Namespace) -> int:
    from policy.diffusion.checkpoint import load_checkpoint
    from policy.pushl.dagger import check_training_seeds, collect
    from s2r.argtypes import same_file
    from s2r.core.errors import S2RError

    check_training_seeds(args.seeds)
    if same_file(args.checkpoint, args.out):
        raise S2RError(f"--out {args.out} is the --checkpoint itself; choose another output file")
    load_checkpoint(args.checkpoint)  # missing / foreign files fail here, before any work
    res = collect(args.checkpoint, args.seeds, args.out, max_steps=args.max_steps, workers=args.workers,
                  expert=args.expert, replan_every=args.replan_every, progress=True)
    if args.json:
        print_json(res)
    else:
        print(f"collected {res['windows']} windows from {res['episodes']} rollouts ({res['successes']} successes); "
              f"labelling {res['label_seconds']:.1f} s ({res['seconds_per_label']} s per label); wrote {res['path']}",
              file=sys.stderr)
    return 0


def _export(args: argparse.Namespace) -> int:
    from policy.diffusion.checkpoint import export_checkpoint
    from s2r.argtypes import same_file
    from s2r.core.errors import S2RError

    if same_file(args.checkpoint, args.out):
        raise S2RError(f"--out {args.out} is the --checkpoint itself; choose another output file")
    out = export_checkpoint(args.checkpoint, args.out)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)", file=sys.stderr)
    return 0
