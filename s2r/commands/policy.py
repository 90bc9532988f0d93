"""``s2r policy``: train, evaluate, select and export the Push-L diffusion policies (ours,
ours-no-inv, dp) and collect on-policy expert labels for them (DAgger)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from policy.diffusion.config import MAX_CANDIDATES, PRECISIONS, PREDICTION_TYPES, SAMPLERS, T0_TERMS, TIMESTEP_SAMPLERS, WINDOW_SETS
from policy.pushl.policy import EXPERTS
from policy.pushl.task import STARTS, STARTS_HELP
from s2r import argtypes as at
from s2r.commands._util import add_group, print_json
from s2r.core.errors import S2RError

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
                   help="continue from OUT/last.pt (same --data, --extra-data and --extra-demos required)")
    p.add_argument("--extra-data", action="append", default=[], metavar="COLLECTED",
                   help="collected windows (`s2r policy collect`), drawn with the demonstration windows, uniformly "
                        "over all windows; repeatable")
    p.add_argument("--extra-demos", action="append", default=[], metavar="DEMOS",
                   help="another demonstrations file whose windows (as --windows says) are drawn as extra windows, "
                        "beside --extra-data: with --extra-fraction F they make that share of each batch; repeatable")
    p.add_argument("--init", default=None, metavar="CKPT",
                   help="fine-tune: a new run in --out starting from CKPT's weights, EMA, normalisers and configs "
                        "(fresh optimiser and schedule over --steps; the network cannot change)")
    p.add_argument("--lr", type=at.positive_float(), default=None, help="peak learning rate (default 1e-3)")
    p.add_argument("--threads", type=at.positive_int(), default=None, help="torch threads (default 1)")
    p.add_argument("--device", default="cpu", metavar="DEVICE",
                   help="where the network trains: cpu (default), cuda, cuda:N, or auto (the GPU when torch sees "
                        "one); batches and noise are drawn on the CPU either way, and checkpoints hold CPU tensors, "
                        "so a GPU run resumes and plans on a CPU; may change on --resume")
    p.add_argument("--checkpoint-every", type=at.positive_int(), default=None,
                   help="write last.pt every N steps (default 1000)")
    p.add_argument("--eval-every", type=at.nonneg_int(), default=None, help="closed-loop check every N steps (default off)")
    p.add_argument("--eval-episodes", type=at.positive_int(), default=None, help="episodes per periodic check (default 4)")
    p.add_argument("--down-dims", default=None, type=at.int_list(1, None, "channel counts"),
                   help="U-Net channels (default 64,128) (new runs only)")
    p.add_argument("--cond-encoder", default=None, type=at.int_list(1, None, "layer widths"), metavar="W1,W2,...",
                   help="an MLP of these widths encodes the observation before the U-Net's FiLM conditioning "
                        "(default none: the normalised observation as it is) (new runs only)")
    p.add_argument("--horizon", type=at.int_in(2, 256, "a number of predicted steps"), default=None,
                   help="prediction horizon T_p: predicted states (ours, ours-no-inv) or actions (dp) per plan, "
                        "the T_s observed steps included (default 16, the paper's) (new runs only)")
    p.add_argument("--relative-states", action="store_true", default=None,
                   help="state variants: diffuse each state relative to the current one, scaled so the training "
                        "windows span [-1, 1] (finer sim units per normalised unit) (new runs only)")
    p.add_argument("--pusher-relative-cond", action="store_true", default=None,
                   help="also condition on every observed keypoint relative to the pusher (keypoint minus pusher "
                        "per axis, normalised units) (new runs only)")
    p.add_argument("--frame", choices=["world", "block"], default=None,
                   help="see each window from the table (world, default) or from the block nearest the pusher "
                        "(block: states and actions turned into that block's frame, its pose in the condition) "
                        "(new runs only)")
    p.add_argument("--goal-condition", action="store_true", default=None,
                   help="with --frame block: also condition on the goal error in the block's frame (each keypoint's "
                        "offset to the nearer goal tiling) (new runs only)")
    p.add_argument("--inverse-history", type=at.int_in(1, 16, "a number of states"), default=None, metavar="T_H",
                   help="ours: states up to the one acted from that the inverse model reads (T_h; at most T_s; "
                        "default 1: a_t from s_t, s_t+1, s_t+2; 2 adds s_t-1, so the first action's velocity "
                        "comes from the two observed states) (new runs only)")
    p.add_argument("--seed", type=at.seed, default=None, help="training RNG seed (default 0)")
    p.add_argument("--pusher-loss-weight", type=at.positive_float(), default=None,
                   help="weight of the 2 pusher entries in L_pred (state variants; default 1 = plain mean); "
                        "may change on --resume")
    p.add_argument("--augment", choices=["none", "rot180"], default=None,
                   help="rot180: also train on windows turned by pi about the goal rectangle's centre "
                        "(the swapped tiling; windows near a wall are left as they are) (new runs only; default none)")
    p.add_argument("--extra-fraction", type=at.float_in(0.0, 1.0, hi_open=True), default=None,
                   help="share of each batch drawn from the --extra-data and --extra-demos windows (default 0 = uniform over all "
                        "windows, each source by its window count)")
    p.add_argument("--windows", choices=list(WINDOW_SETS), default=None,
                   help="demonstration windows trained on: all (default), or plan-starts: only those whose labelled "
                        "step is one where the expert planned from the state (their future is a function of the "
                        "state; needs demonstrations that record plan_start)")
    p.add_argument("--minutes", type=at.positive_float("minutes"), default=None,
                   help="stop this run after M minutes of wall time (last.pt written; --resume continues)")
    p.add_argument("--input-perturbation", type=at.float_in(0.0, 1.0), default=None,
                   help="gamma of input perturbation: x_t from eps + gamma * xi, target from the clean eps "
                        "(default 0 = off; the authors' 0.1); may change on --resume")
    p.add_argument("--vlb-weight", type=at.nonneg_float(), default=None,
                   help="lambda of L_simple + lambda * T * L_vlb (default 0.001, T = 100: 0.1 in all); "
                        "may change on --resume")
    p.add_argument("--t0-term", choices=list(T0_TERMS), default=None,
                   help="t = 0 decoder likelihood of L_vlb: gaussian (continuous, can be negative; default) or "
                        "discretized (bins of --t0-bin-width, >= 0); may change on --resume")
    p.add_argument("--t0-bin-width", type=at.float_in(0.0, 2.0, lo_open=True), default=None,
                   help="bin width of the discretized t = 0 term, normalised units (default 2/255)")
    p.add_argument("--prediction-type", choices=list(PREDICTION_TYPES), default=None,
                   help="what the U-Net regresses: epsilon (the paper's), sample (x_0) or v (default) (new runs only)")
    p.add_argument("--timestep-sampler", choices=list(TIMESTEP_SAMPLERS), default=None,
                   help="training timestep law: loss-aware (default), uniform, or inference-steps (uniform over "
                        "the timesteps the default --inference-steps visit, weight 1) (new runs only)")
    p.add_argument("--ema-power", type=at.nonneg_float(), default=None,
                   help="EMA warm-up decay = min(cap, 1 - (1 + n)^-power) (Diffusion Policy: 0.75); "
                        "default 0 = min(cap, (1 + n) / (10 + n)) (new runs only)")
    p.add_argument("--ema-max-decay", type=at.float_in(0.0, 1.0, hi_open=True), default=None,
                   help="EMA decay cap (default 0.999; Diffusion Policy 0.9999) (new runs only)")
    p.add_argument("--adam-betas", type=_betas, default=None,
                   help="AdamW beta1,beta2 in [0, 1) (default 0.9,0.999; the authors' 0.95,0.999) (new runs only)")
    _add_sampling_args(p, "the checkpoint's default sampling (periodic checks and `eval` use it); may change on --resume")
    p.set_defaults(func=_train)

    e = sub.add_parser("eval", help="Closed-loop success on Push-L test seeds.")
    e.add_argument("--checkpoint", default=None,
                   help="policy checkpoint (.pt; default: the shipped fixtures/policy/ours.pt, as `s2r run`)")
    e.add_argument("--seeds", default=DEFAULT_SEEDS, help=f"seeds A-B or a comma list (default {DEFAULT_SEEDS})")
    e.add_argument("--episodes", type=at.positive_int(), default=None, help="use only the first N seeds")
    e.add_argument("--max-steps", type=at.positive_int(), default=500, help="step limit per episode (default 500)")
    e.add_argument("--readout", choices=["inverse", "pusher", "action"], default=None,
                   help="action read-out (default: the variant's; 'pusher' on an ours checkpoint = ours-no-inv ablation)")
    _add_sampling_args(e, "overrides the checkpoint's; no retraining")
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
    c.add_argument("--expert", type=at.expert_spec, default="expert", metavar="NAME[:FIELD=VALUE,...]",
                   help=f"labelling expert: {', '.join(EXPERTS)}, optionally with config overrides "
                        "(e.g. expert:place_slack=2; default: the state expert)")
    c.add_argument("--replan-every", type=at.positive_int(), default=4,
                   help="the expert re-plans from the state after this many targets (default 4)")
    c.add_argument("--actor", choices=["policy", "perturbed-expert"], default="policy",
                   help="who drives the rollouts: the checkpoint (DAgger, default) or the expert with injected "
                        "disturbances (pusher held / target offset; labels at and just after them; the checkpoint "
                        "then only gives the window horizons)")
    c.add_argument("--perturb-gap", type=at.int_list(1, None, "steps"), default=[20, 50], metavar="LO,HI",
                   help="perturbed-expert: expert steps between disturbances, uniform in [LO, HI] (default 20,50)")
    c.add_argument("--perturb-length", type=at.int_list(1, None, "steps"), default=[3, 10], metavar="LO,HI",
                   help="perturbed-expert: steps a disturbance lasts (default 3,10)")
    c.add_argument("--perturb-hold", type=at.float_in(0.0, 1.0), default=0.5,
                   help="perturbed-expert: share of disturbances that hold the pusher still (default 0.5)")
    c.add_argument("--perturb-offset", type=at.float_list(2, "sim units"), default=[10.0, 40.0], metavar="LO,HI",
                   help="perturbed-expert: offset targets lie LO-HI sim units from the pusher (default 10,40)")
    c.add_argument("--label-after", type=at.nonneg_int(), default=12,
                   help="perturbed-expert: steps after a disturbance that are still labelled (default 12)")
    c.add_argument("--starts", choices=STARTS, default="seed", help=STARTS_HELP)
    c.add_argument("--json", action="store_true", help="print the counts as JSON on stdout")
    c.set_defaults(func=_collect)

    c = sub.add_parser("select", help="Pick a run's best EMA snapshot by closed-loop rollouts on validation seeds.")
    c.add_argument("--run", required=True, action="append",
                   help="a `policy train --out` folder (its ema_<step>.pt and last.pt); repeat it to screen "
                        "several runs (e.g. training seeds of one configuration) together")
    c.add_argument("--steps", type=at.int_list(0, None, "training steps >= 0"), default=None,
                   help="only the snapshots at these training steps, e.g. 20000,30000 (default: every one)")
    c.add_argument("--seeds", required=True,
                   help="validation seeds A-B or a comma list (the test seeds 100000-100049 are refused)")
    c.add_argument("--confirm-seeds", type=at.seed_range, default=None,
                   help="fresh validation seeds (none of --seeds): the screen's best is judged again on them, "
                        "against --against if given, and exported only if it wins there")
    c.add_argument("--against", default=None,
                   help="with --confirm-seeds: the incumbent checkpoint (e.g. the shipped fixtures/policy/ours.pt); "
                        "the screen's best must beat it on --confirm-seeds (a tie keeps the incumbent)")
    c.add_argument("--max-steps", type=at.positive_int(), default=500, help="step limit per episode (default 500)")
    c.add_argument("--workers", type=at.int_in(1, 256, "a number of processes"), default=1,
                   help="candidates evaluated in parallel, one process each (default 1)")
    c.add_argument("--out", type=at.output_file((".pt",), "checkpoint"), default=None,
                   help="export the chosen snapshot here (slim, as `policy export`; written atomically)")
    c.add_argument("--json", action="store_true", help="print every row and the choice as JSON on stdout")
    _add_sampling_args(c, "overrides every candidate's (written into the exported file)")
    c.set_defaults(func=_select)

    x = sub.add_parser("export", help="Write a slim copy of a checkpoint (EMA weights, config, normalisers).")
    x.add_argument("--checkpoint", required=True)
    x.add_argument("--out", required=True, type=at.output_file((".pt",), "checkpoint"))
    _add_sampling_args(x, "written into the exported file's config (default: the checkpoint's)")
    x.set_defaults(func=_export)


def _betas(text: str) -> tuple[float, float]:
    """``--adam-betas B1,B2``: two finite numbers in [0, 1)."""
    b = at.float_list(2, "numbers in [0, 1)")(text)
    if not all(0.0 <= v < 1.0 for v in b):
        raise argparse.ArgumentTypeError(f"must be 2 comma-separated numbers in [0, 1), got {text!r}")
    return (b[0], b[1])


def _add_sampling_args(p: argparse.ArgumentParser, scope: str) -> None:
    """The inference-sampling flags shared by train, eval, select and export (``scope`` ends each help)."""
    p.add_argument("--sampler", choices=list(SAMPLERS), default=None,
                   help="ddim (deterministic with --eta 0), ddpm (stochastic, learned-range variance) or dpmpp2m "
                        f"(DPM-Solver++(2M), deterministic, second order: fewer steps for DDIM's plans); {scope}")
    p.add_argument("--inference-steps", "--denoise-steps", dest="inference_steps", type=at.positive_int(), default=None,
                   help=f"denoising steps (respaced below the training T = 100); {scope}")
    p.add_argument("--eta", type=at.float_in(0.0, 1.0), default=None,
                   help=f"DDIM stochasticity in [0, 1] (0 deterministic; ddim only); {scope}")
    p.add_argument("--temperature", type=at.nonneg_float(), default=None,
                   help=f"initial-noise temperature, x_T = T * N(0, I); {scope}")
    p.add_argument("--candidates", type=at.int_in(1, MAX_CANDIDATES, "a number of plans"), default=None, metavar="N",
                   help="plans sampled per planning call; the one whose predicted blocks end nearest the goal runs "
                        f"(state variants only; default 1); {scope}")
    p.add_argument("--candidates-kept", type=at.int_in(0, MAX_CANDIDATES, "a number of plans"), default=None,
                   metavar="K", help="denoise only the K candidates nearest the goal after --cut-after steps "
                                     f"(0 = all, the default); {scope}")
    p.add_argument("--cut-after", type=at.positive_int(), default=None, metavar="S",
                   help=f"denoising steps run on all candidates before the --candidates-kept cut (default 4); {scope}")
    p.add_argument("--precision", choices=list(PRECISIONS), default=None,
                   help="the U-Net's arithmetic at inference: fp32 (as trained) or bf16 (CPU bfloat16 autocast: "
                        "faster on a CPU with native bfloat16, about 0.6%% off fp32's output; fp32 where the CPU "
                        f"lacks it); {scope}")


def _sampling(args: argparse.Namespace) -> dict[str, Any]:
    """The given sampling flags as :func:`policy.diffusion.config.with_sampling` keywords."""
    kw = {"sampler": args.sampler, "num_steps": args.inference_steps, "temperature": args.temperature,
          "eta": args.eta, "candidates": args.candidates, "kept": args.candidates_kept, "cut_after": args.cut_after,
          "precision": args.precision}
    return {k: v for k, v in kw.items() if v is not None}


def _train(args: argparse.Namespace) -> int:
    from policy.diffusion.trainer import train

    t_over: dict[str, Any] = {}
    for key, attr in (("lr", "lr"), ("num_threads", "threads"), ("checkpoint_every", "checkpoint_every"),
                      ("eval_every", "eval_every"), ("eval_episodes", "eval_episodes"), ("seed", "seed"),
                      ("augment", "augment"), ("extra_fraction", "extra_fraction"), ("windows", "windows")):
        if getattr(args, attr) is not None:
            t_over[key] = getattr(args, attr)
    p_over: dict[str, Any] = {}
    if args.down_dims:
        p_over["unet.down_dims"] = tuple(args.down_dims)
    if args.cond_encoder:
        p_over["unet.cond_encoder_dims"] = tuple(args.cond_encoder)
    if args.horizon is not None:
        p_over["T_p"] = args.horizon
    if args.pusher_loss_weight is not None:
        p_over["pusher_loss_weight"] = args.pusher_loss_weight
    if args.relative_states:
        p_over["relative_states"] = True
    if args.pusher_relative_cond:
        p_over["pusher_relative_cond"] = True
    if args.frame is not None:
        p_over["frame"] = args.frame
    if args.goal_condition:
        p_over["goal_condition"] = True
    if args.inverse_history is not None:
        p_over["inverse.T_h"] = args.inverse_history
    for key, attr in (("input_perturbation", "input_perturbation"), ("vlb_weight", "vlb_weight"),
                      ("t0_term", "t0_term"), ("t0_bin_width", "t0_bin_width"),
                      ("timestep_sampler", "timestep_sampler"), ("prediction_type", "prediction_type"),
                      ("sampler", "sampler"),
                      ("num_inference_steps", "inference_steps"), ("init_noise_temperature", "temperature"),
                      ("ddim_eta", "eta"), ("num_candidates", "candidates"), ("candidates_kept", "candidates_kept"),
                      ("cut_after_steps", "cut_after"), ("precision", "precision")):
        if getattr(args, attr) is not None:
            p_over[f"diffusion.{key}"] = getattr(args, attr)
    if args.eta and (args.sampler or "ddim") != "ddim":
        raise S2RError(f"--eta {args.eta:g} applies to --sampler ddim only")
    for key in ("ema_power", "ema_max_decay", "adam_betas"):
        if getattr(args, key) is not None:
            t_over[key] = getattr(args, key)
    tr = train(args.data, args.variant, args.out, steps=args.steps, batch_size=args.batch, resume=args.resume,
               policy_overrides=p_over, train_overrides=t_over, max_minutes=args.minutes,
               extra_data=args.extra_data, init=args.init, extra_demos=args.extra_demos, device=args.device)
    from policy.diffusion.trainer import device_label

    print(f"trained {args.variant} on {device_label(tr.device)}: {tr.step} steps, {tr.train_seconds / 60:.1f} min; "
          f"checkpoint {tr.out_dir / 'last.pt'}", file=sys.stderr)
    return 0


def _eval(args: argparse.Namespace) -> int:
    from policy.diffusion.evaluation import evaluate_with_latency
    from policy.diffusion.runtime import load_policy_from_checkpoint
    from policy.pushl.evaluate import parse_seed_range

    from s2r.defaults import FIXTURES

    seeds = parse_seed_range(args.seeds)
    if args.episodes is not None:
        seeds = seeds[: args.episodes]
    if args.checkpoint is None:
        args.checkpoint = str(FIXTURES / "policy" / "ours.pt")  # the shipped default, as `s2r run`
    pol = load_policy_from_checkpoint(args.checkpoint, readout=args.readout, action_steps=args.action_steps,
                                      diffusion=_sampling(args))
    res = evaluate_with_latency(pol, seeds, max_steps=args.max_steps, progress=True)
    res["checkpoint"] = str(Path(args.checkpoint))
    res["variant"] = pol.cfg.variant
    res["readout"] = args.readout or pol.model.default_readout
    res["action_steps"] = pol.cfg.T_a
    d = pol.cfg.diffusion
    res["sampling"] = {"sampler": d.sampler, "inference_steps": d.num_inference_steps,
                       "temperature": d.init_noise_temperature, "eta": d.ddim_eta, "candidates": d.num_candidates,
                       "candidates_kept": d.kept_candidates, "cut_after": d.cut_after_steps, "precision": d.precision}
    if args.json:
        print_json(res)
    else:
        print(f"{pol.name}: success {res['success_rate']:.3f} ({res['episodes']} episodes), "
              f"score {res['mean_score']:.3f}, inference {res['inference_ms_median']:.1f} ms median "
              f"({res['inference_ms_p95']:.1f} ms p95)")
    return 0


def _collect(args: argparse.Namespace) -> int:
    from policy.pushl.dagger import collect
    from s2r.argtypes import same_file
    from s2r.core.errors import S2RError

    if same_file(args.checkpoint, args.out):
        raise S2RError(f"--out {args.out} is the --checkpoint itself; choose another output file")
    perturb = None
    if args.actor == "perturbed-expert":
        from policy.pushl.perturbed_expert import PerturbConfig

        # (--perturb-offset is two numbers by its type already)
        for flag, v in (("--perturb-gap", args.perturb_gap), ("--perturb-length", args.perturb_length)):
            if len(v) != 2:
                raise S2RError(f"{flag} {','.join(map(str, v))}: expected two numbers LO,HI")
        perturb = PerturbConfig(gap=tuple(args.perturb_gap), length=tuple(args.perturb_length),
                                hold_fraction=args.perturb_hold, offset=tuple(args.perturb_offset),
                                label_after=args.label_after)
    # collect() refuses test seeds, a missing or foreign checkpoint, an unknown expert and a bad
    # perturbation before any rollout
    res = collect(args.checkpoint, args.seeds, args.out, max_steps=args.max_steps, workers=args.workers,
                  expert=args.expert, replan_every=args.replan_every, progress=True,
                  actor=args.actor, perturb=perturb, starts=args.starts)
    if args.json:
        print_json(res)
    else:
        print(f"collected {res['windows']} windows from {res['episodes']} rollouts ({res['successes']} successes); "
              f"labelling {res['label_seconds']:.1f} s ({res['seconds_per_label']} s per label); wrote {res['path']}",
              file=sys.stderr)
    return 0


def _select(args: argparse.Namespace) -> int:
    from policy.diffusion.checkpoint import load_checkpoint
    from policy.diffusion.runtime import sampled_config
    from policy.diffusion.selection import (best_row, check_fresh_seeds, check_validation_seeds, confirm_best,
                                            evaluate_snapshots, export_selected, list_snapshots)
    from policy.pushl.evaluate import parse_seed_range
    from s2r.argtypes import same_file

    seeds = check_validation_seeds(parse_seed_range(args.seeds))
    confirm_seeds = check_fresh_seeds(seeds, args.confirm_seeds) if args.confirm_seeds is not None else None
    if args.against is not None:
        if confirm_seeds is None:
            raise S2RError("--against needs --confirm-seeds (the incumbent is judged on the fresh seeds only)")
        if not Path(args.against).is_file():
            raise S2RError(f"--against {args.against}: no such checkpoint file (expected a .pt, e.g. fixtures/policy/ours.pt)")
    snaps = [s for run in args.run for s in list_snapshots(run, args.steps)]
    if args.out is not None:
        for path in [s.path for s in snaps] + ([Path(args.against)] if args.against else []):
            if same_file(path, args.out):
                raise S2RError(f"--out {args.out} is one of the candidates' checkpoints; choose another output file")
    diffusion = _sampling(args)
    sampled_config(load_checkpoint(snaps[0].path), diffusion)  # refused before any rollout (e.g. --candidates on dp)
    print(f"select: {len(snaps)} candidates from {len(args.run)} run(s) x {len(seeds)} seeds "
          f"({args.max_steps} steps max)", file=sys.stderr)
    rows = [dict(r, stage="screen") for r in
            evaluate_snapshots(snaps, seeds, args.max_steps, {"diffusion": diffusion}, workers=args.workers)]
    best = best_row(rows)
    chosen, confirm_rows = best, []
    if confirm_seeds is not None:
        print(f"confirm: the screen's best (step {best['step']}, {best['path']}) on {len(confirm_seeds)} fresh seeds"
              + (f" against {args.against}" if args.against else ""), file=sys.stderr)
        chosen, confirm_rows = confirm_best(best, args.against, confirm_seeds, args.max_steps, {"diffusion": diffusion},
                                            workers=args.workers)
        confirm_rows = [dict(r, stage="confirm") for r in confirm_rows]
        chosen = dict(chosen, stage="confirm")
    kept = confirm_seeds is not None and chosen.get("role") == "incumbent"
    all_seeds = seeds + (confirm_seeds or [])
    out = None
    if args.out and not kept:
        out = export_selected(chosen, args.out, all_seeds, args.max_steps, diffusion, rows + confirm_rows)
    if args.json:
        print_json({"rows": rows, "best": best, "confirm_rows": confirm_rows, "chosen": chosen,
                    "kept_incumbent": kept, "out": str(out) if out else None, "seeds": [seeds[0], seeds[-1]],
                    "episodes": len(seeds), "confirm_seeds": [confirm_seeds[0], confirm_seeds[-1]] if confirm_seeds else None,
                    "max_steps": args.max_steps, "sampling": diffusion})
    else:
        many = len(args.run) > 1
        print(f"{'stage':>7}  {'step':>8}  {'success':>7}  {'score':>6}  file")
        for r in rows + confirm_rows:
            mark = "  <- best" if r is best else ("  <- chosen" if r["stage"] == "confirm" and r["path"] == chosen["path"] else "")
            name = str(Path(r["path"]).relative_to(Path(r["path"]).parent.parent)) if many else Path(r["path"]).name
            print(f"{r['stage']:>7}  {r['step']:>8}  {r['success_rate']:>7.3f}  {r['mean_score']:>6.3f}  {name}{mark}")
        if kept:
            print(f"kept {args.against}: the screen's best did not beat it on --confirm-seeds; nothing exported",
                  file=sys.stderr)
        if out:
            print(f"wrote {out} (step {chosen['step']} of {chosen['path']})", file=sys.stderr)
    return 0


def _export(args: argparse.Namespace) -> int:
    from policy.diffusion.checkpoint import export_checkpoint
    from s2r.argtypes import same_file
    from s2r.core.errors import S2RError

    if same_file(args.checkpoint, args.out):
        raise S2RError(f"--out {args.out} is the --checkpoint itself; choose another output file")
    sampling = _sampling(args)
    out = export_checkpoint(args.checkpoint, args.out, diffusion=sampling or None)
    how = ", sampling " + ", ".join(f"{k}={v}" for k, v in sampling.items()) if sampling else ""
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB{how})", file=sys.stderr)
    return 0
