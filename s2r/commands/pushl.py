"""``s2r pushl``: the Push-L simulation: evaluate policies, make demonstrations, replay, render."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from policy.pushl.policy import EXPERTS
from policy.pushl.task import STARTS, STARTS_HELP
from s2r import argtypes as at
from s2r.commands._util import add_group, print_json
from s2r.core.errors import S2RError
from s2r.core.json_file import load_json


POLICY_HELP = ("'expert' (plans from the state alone), 'expert-smoothed' (the medoid of its plans from "
               "nudged states, 9x the planning time), 'expert-legacy' (the planner with memory) "
               "or a .pt checkpoint; an expert may take config overrides, e.g. expert:place_slack=2 "
               "(default: expert)")



def register(subparsers: Any) -> None:
    _, sub = add_group(subparsers, "pushl", "Push-L simulation: evaluate, demonstrations, replay, render")

    p = sub.add_parser("eval", help="evaluate a policy with the seed's protocol (success rate, score)")
    p.add_argument("--policy", default="expert", help=POLICY_HELP)
    p.add_argument("--replan-every", type=at.positive_int(), default=None, metavar="K",
                   help="experts only: re-plan from the state every K steps with no memory (what a learned "
                        "policy with T_a = K does; default: the expert's own schedule)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--seeds", help="seed range A-B inclusive or a comma list (default: 100000-100049)")
    src.add_argument("--init-states", help="JSON list of [u0, v0, theta0, u1, v1, theta1, agent_u, agent_v]")
    p.add_argument("--episodes", type=at.positive_int(), help="use only the first N episodes")
    p.add_argument("--max-steps", type=at.positive_int(), default=500, help="step limit per episode (default 500)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")
    p.set_defaults(func=_eval)

    p = sub.add_parser("demos", help="generate expert demonstrations (robomimic HDF5)")
    p.add_argument("--episodes", type=at.positive_int(), required=True, help="number of successful demonstrations")
    p.add_argument("--out", required=True, type=at.output_file(), help="output .hdf5 file")
    p.add_argument("--seed-start", type=at.seed, default=1000, help="first seed (default 1000); test seeds are skipped")
    p.add_argument("--workers", type=at.int_in(1, 256, "a number of processes"), default=2,
                   help="worker processes (default 2)")
    p.add_argument("--max-steps", type=at.positive_int(), default=500, help="step limit per episode (default 500)")
    p.add_argument("--expert", type=at.expert_spec, default="expert", metavar="NAME[:FIELD=VALUE,...]",
                   help=f"the demonstrator: {', '.join(EXPERTS)}, optionally with config overrides "
                        "(e.g. expert:place_slack=2; default: expert, the state-consistent planner)")
    p.add_argument("--replan-every", type=at.positive_int(), default=None, metavar="K",
                   help="the demonstrator re-plans from the state every K steps "
                        "(default: the state expert's 4; the legacy planner keeps its memory)")
    p.add_argument("--starts", choices=STARTS, default="seed", help=STARTS_HELP)
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.set_defaults(func=_demos)

    p = sub.add_parser("replay", help="replay a JSON list of actions from a state")
    p.add_argument("--init-state", required=True, help="'u0,v0,theta0,u1,v1,theta1,agent_u,agent_v'")
    p.add_argument("--actions", required=True, help="JSON file: a list of [u, v] targets")
    p.add_argument("--json", action="store_true", help="print states and scores as JSON on stdout")
    p.set_defaults(func=_replay)

    p = sub.add_parser("render", help="write a video of an episode")
    p.add_argument("--seed", type=at.seed, required=True)
    p.add_argument("--policy", default="expert", help=POLICY_HELP)
    p.add_argument("--replan-every", type=at.positive_int(), default=None, metavar="K",
                   help="experts only: re-plan from the state every K steps with no memory")
    p.add_argument("--out", required=True, type=at.output_file((".mp4",), "video (OpenCV mp4v)"), help="output .mp4")
    p.add_argument("--max-steps", type=at.positive_int(), default=500)
    p.add_argument("--size", type=at.int_in(16, 4096, "a frame size in pixels"), default=384,
                   help="frame size in pixels (default 384)")
    p.set_defaults(func=_render)


def _eval(args: argparse.Namespace) -> int:
    from policy.pushl.evaluate import evaluate_policy, load_init_states, load_policy, parse_seed_range

    if args.max_steps < 1:
        raise S2RError(f"--max-steps must be >= 1, got {args.max_steps}")
    policy = load_policy(args.policy, replan_every=args.replan_every)
    seeds, inits = None, None
    if args.init_states:
        inits = load_init_states(args.init_states)
    else:
        seeds = parse_seed_range(args.seeds) if args.seeds else list(range(100000, 100050))
    if args.episodes is not None:
        if args.episodes < 1:
            raise S2RError(f"--episodes must be >= 1, got {args.episodes}")
        seeds = seeds[: args.episodes] if seeds is not None else None
        inits = inits[: args.episodes] if inits is not None else None
    res = evaluate_policy(policy, seeds=seeds, init_states=inits, max_steps=args.max_steps, progress=True)
    res["policy"] = args.policy
    res["replan_every"] = args.replan_every
    if args.json:
        print_json(res)
    else:
        print(
            f"success rate {res['success_rate']:.3f} ({round(res['success_rate'] * res['episodes'])}/"
            f"{res['episodes']}), mean score {res['mean_score']:.3f}, mean steps {res['mean_steps']:.1f}",
            file=sys.stderr,
        )
    return 0


def _demos(args: argparse.Namespace) -> int:
    from policy.pushl.demos import generate_demos

    res = generate_demos(
        args.out, args.episodes, seed_start=args.seed_start, workers=args.workers, max_steps=args.max_steps,
        expert=args.expert, replan_every=args.replan_every, starts=args.starts,
    )
    if args.json:
        print_json(res)
    else:
        print(
            f"wrote {res['demos']} demos ({res['total_samples']} samples, {res['bytes'] / 1e6:.1f} MB) to "
            f"{res['path']}; expert success {res['success_rate']:.0%} of {res['attempted']} episodes",
            file=sys.stderr,
        )
    return 0


def _parse_state(text: str) -> list[float]:
    import math

    try:
        vals = [float(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        vals = []
    if len(vals) != 8 or not all(math.isfinite(v) for v in vals):
        raise S2RError(f"--init-state {text!r}: expected 8 comma-separated numbers u0,v0,theta0,u1,v1,theta1,agent_u,agent_v")
    return vals


def _replay(args: argparse.Namespace) -> int:
    import numpy as np

    from policy.pushl.env import PushLEnv

    state = _parse_state(args.init_state)
    p = Path(args.actions)
    actions = load_json(p, "--actions")
    try:
        arr = np.asarray(actions, dtype=float) if isinstance(actions, list) else None
    except (TypeError, ValueError):  # strings, ragged entries
        arr = None
    if arr is None or arr.size == 0 or arr.ndim != 2 or arr.shape[1] != 2 or not np.all(np.isfinite(arr)):
        raise S2RError(f"--actions {p}: expected a non-empty JSON list of [u, v] pairs of finite numbers")
    env = PushLEnv()
    env.reset(state=state)
    states, rewards, success = [], [], []
    for a in arr.reshape(-1, 2):
        _, r, ok, _, info = env.step(a)
        states.append(info["state"])
        rewards.append(r)
        success.append(ok)
    out = {"states": states, "rewards": rewards, "success": success, "steps": len(states)}
    if args.json:
        print_json(out)
    else:
        last = states[-1] if states else env.get_state()
        print(f"{len(states)} steps; final state {np.round(last, 3).tolist()}; "
              f"final reward {rewards[-1] if rewards else 0.0:.3f}", file=sys.stderr)
    return 0


def _render(args: argparse.Namespace) -> int:
    from policy.pushl.env import PushLEnv
    from policy.pushl.render import write_video
    from policy.pushl.evaluate import load_policy, run_episode

    policy = load_policy(args.policy, replan_every=args.replan_every)
    frames: list = []
    r = run_episode(policy, PushLEnv(), seed=args.seed, max_steps=args.max_steps, frames=frames, render_size=args.size)
    write_video(frames, args.out, fps=10.0)
    print(f"wrote {len(frames)} frames to {args.out}; success {r.success} in {r.steps} steps, "
          f"max reward {r.max_reward:.3f}", file=sys.stderr)
    return 0
