"""``s2r run``: the closed loop (the README's main job)."""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from s2r import argtypes as at
from s2r.commands._util import print_json
from s2r.core import interrupts


def _initial_states(args: argparse.Namespace) -> list[tuple[str, np.ndarray]]:
    from policy.pushl.task import reset_state
    from policy.pushl.evaluate import load_named_init_states

    if args.init_states:
        pairs = load_named_init_states(args.init_states)
        return pairs[: args.episodes] if args.episodes else pairs
    from s2r.loop.session import DEFAULT_SEED

    seed0 = DEFAULT_SEED if args.seed is None else args.seed
    return [(f"seed {seed0 + i}", reset_state(seed0 + i)) for i in range(args.episodes or 1)]


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from s2r.core.errors import S2RError

    if args.max_steps < 1:
        raise S2RError(f"--max-steps must be at least 1, got {args.max_steps}")
    if args.episodes is not None and args.episodes < 1:
        raise S2RError(f"--episodes must be at least 1, got {args.episodes}")
    if not args.max_tip_speed > 0:  # also refuses NaN (the argument type already does)
        raise S2RError(f"--max-tip-speed must be positive m/s, got {args.max_tip_speed}")
    if args.seed is not None and args.seed + (args.episodes or 1) - 1 > at.SEED_MAX:
        raise S2RError(f"--seed {args.seed} with {args.episodes or 1} episodes passes the largest seed {at.SEED_MAX}")
    _check_perturb(args, None)
    if args.scene != "synthetic":
        return _run_real(args)
    from transforms.sim_mapping import SimMapping

    _check_perturb(args, SimMapping())  # the synthetic table's mapping (s2r.scene.config.SceneConfig)
    from s2r.loop.session import SessionConfig, SyntheticSession  # the simulators: synthetic table only

    episodes = _initial_states(args)
    cams = tuple(c.strip() for c in args.cameras.split(",") if c.strip()) if args.cameras else None
    if cams is not None:
        from s2r.defaults import CAMERA_NAMES

        unknown = [c for c in cams if c not in CAMERA_NAMES]
        if unknown or not cams:
            raise S2RError(f"--cameras: unknown camera(s) {', '.join(unknown) or '(none given)'}; "
                           f"the synthetic table has {', '.join(CAMERA_NAMES)}")
    cfg = SessionConfig(
        policy=args.policy or SessionConfig.policy,
        physics=args.physics,
        sensor_noise=not args.ideal_sensors,
        max_steps=args.max_steps,
        cameras=cams,
        rrd=args.rrd,
        perception=args.perception,
        max_tip_speed_mps=args.max_tip_speed,
        arm=args.arm,
        shadows=not args.no_shadows,
        perturbations=tuple(args.perturb or ()),
    )
    print(f"[s2r run] building the synthetic table (MuJoCo, 4 cameras) and loading policy {cfg.policy}", file=sys.stderr)
    session = SyntheticSession(cfg)
    logger = None
    results = []
    t0 = time.perf_counter()
    stopped = True
    try:
        if args.rrd:
            from s2r.loop.rerun_log import LoopRerunLogger

            logger = LoopRerunLogger(args.rrd, session.rig)
        for name, state in episodes:
            bar = tqdm(total=cfg.max_steps, desc=f"episode {name}", unit="step", file=sys.stderr, leave=False)

            def on_step(rec, frame, est, bar=bar):
                interrupts.check()
                bar.update(1)
                if logger is not None:
                    logger.log_step(rec, frame, est, session)

            out = session.run_episode(state, on_step=on_step)
            bar.close()
            for ev in out.perturbations or ():
                _print_perturbation(name, ev)
            lat = out.latency.get("loop", {})
            pe = out.perception_error
            print(
                f"[s2r run] {name}: {'SUCCESS' if out.success else 'no success'} after {out.steps} steps "
                f"(max reward {out.max_reward:.3f}, status {out.status}); loop latency median "
                f"{lat.get('median_ms', float('nan')):.1f} ms; perception error median "
                f"{pe.get('trans_err_mm_median', float('nan')):.2f} mm / {pe.get('yaw_err_deg_median', float('nan')):.2f} deg",
                file=sys.stderr,
            )
            results.append((name, state, out))
        stopped = False
    finally:
        if logger is not None:
            # a stopped run (Ctrl-C, an error) still leaves a complete .rrd that says so
            logger.close(note=f"run stopped after {len(results)} of {len(episodes)} episodes" if stopped else None)
        session.close()
    from policy.pushl.task import summarize_episodes

    loop_ms = [o.latency.get("loop", {}).get("median_ms", np.nan) for _, _, o in results] or [np.nan]
    summary = summarize_episodes([o.summary() for _, _, o in results]) | {
        "loop_latency_ms_median": float(np.nanmedian(loop_ms)),
        "policy": cfg.policy,
        "physics": cfg.physics,
        "wall_s": time.perf_counter() - t0,
        "per_episode": [
            {"name": n, "init_state": s.tolist()} | o.summary() for n, s, o in results
        ],
    }
    if args.json:
        print_json(summary)
    else:
        print(
            f"{summary['successes']}/{summary['episodes']} episodes solved; mean score {summary['mean_score']:.3f}; "
            f"loop latency median {summary['loop_latency_ms_median']:.1f} ms (perception + policy + IK)"
        )
    return 0


def _check_perturb(args: argparse.Namespace, mapping) -> None:
    """Refuse ``--perturb`` specs that cannot apply in this run (one line)."""
    if not args.perturb:
        return
    from s2r.core.errors import S2RError
    from s2r.loop.perturbation import PerturbationSpecError, check_against

    try:
        check_against(args.perturb, args.max_steps, mapping)
    except PerturbationSpecError as exc:
        raise S2RError(f"--perturb {exc}") from None


def _print_perturbation(name: str, ev: dict) -> None:
    if not ev["applied"]:
        print(f"[s2r run] {name}: perturbation {ev['spec']} not applied: {ev['reason']}", file=sys.stderr)
        return
    rec = "never" if ev["recovery_steps"] is None else f"after {ev['recovery_steps']} steps"
    acq = ", ".join(f"{b} {'never' if n is None else n}" for b, n in (ev.get("reacquire_frames") or {}).items())
    print(f"[s2r run] {name}: perturbation {ev['spec']} after step {ev['step']} ({ev['description']}; moved "
          + ", ".join(f"{b} {mm:.0f} mm" for b, mm in ev["moved_mm"].items())
          + f"): score {ev['score_before']:.3f} -> {ev['score_after']:.3f}, recovered {rec}"
          + (f"; perception re-acquired in frames: {acq}" if acq else ""), file=sys.stderr)


def _make_robot(spec: str, rig, q0=None):
    from s2r.robot.interfaces import DryRunRobot, RTDEConfig, URRTDERobot
    from s2r.robot.safety import SafetyConfig, SafetyEnvelope

    envelope = SafetyEnvelope(SafetyConfig(workspace=rig.workspace, mode="refuse"), T_world_base=rig.T_world_base)
    if spec == "dry-run":
        return DryRunRobot(q0=q0, envelope=envelope)
    if spec.startswith("ur:"):
        robot = URRTDERobot(RTDEConfig(host=spec[3:]), envelope=envelope)
        robot.connect()
        return robot
    from s2r.core.errors import S2RError

    raise S2RError(f"--robot {spec!r}: expected 'dry-run' or 'ur:HOST' (e.g. ur:192.168.1.10)")


def _run_real(args: argparse.Namespace) -> int:
    """``--scene real`` (RealSense + UR5e or dry run) and ``--scene playback`` (a recording, dry run)."""
    from s2r.core.errors import S2RError
    from s2r.loop.cameras import RealSenseCameras, RecordingPlayback
    from s2r.commands._util import parse_serials
    from s2r.loop.real import build_loop, check_start_height
    from transforms.rig import load_rig

    if not args.rig:
        raise S2RError(f"--scene {args.scene} needs --rig RIG (a calibrated rig with robot.T_world_base)")
    rig = load_rig(args.rig)
    _check_perturb(args, rig.sim_mapping)
    policy = args.policy or "expert"
    if args.scene == "playback":
        if not args.recording:
            raise S2RError("--scene playback needs --recording FILE")
        cams = RecordingPlayback(args.recording, rig)
        robot_spec = "dry-run"
        clock = lambda: cams.reader.stamps()[max(cams.index - 1, 0)]  # noqa: E731  (recorded time)
    else:
        if not args.serials:
            raise S2RError("--scene real needs --serials cam0=SERIAL,cam1=SERIAL,... (see `rs-enumerate-devices`)")
        cams = RealSenseCameras(parse_serials(args.serials), rig=rig)
        robot_spec = args.robot
        clock = time.time
    robot = _make_robot(robot_spec, rig)
    try:
        from s2r.robot.kinematics import get_kinematics

        if args.scene == "real" and robot_spec != "dry-run":
            check_start_height(rig, get_kinematics(rig.tcp_offset_m), robot.get_q())
        operator = None
        if args.perturb:
            from s2r.loop.perturbation import OperatorPrompter

            operator = OperatorPrompter(args.perturb, rig.sim_mapping,
                                        prompt=args.scene == "real" and sys.stdin.isatty())
        loop = build_loop(rig, cams, robot, policy, clock, max_steps=args.max_steps, after_step=operator)
        out = loop.run_episode()
        if operator is not None:
            out.perturbations = operator.report(out.records)
    finally:
        if hasattr(robot, "stop"):
            robot.stop()
        cams.close()
    summary = {"episodes": 1, "successes": int(out.success), "loop_latency_ms_median": out.latency.get("loop", {}).get("median_ms"),
               "scene": args.scene} | out.summary()
    if args.json:
        print_json(summary)
    else:
        print(f"{args.scene}: {'SUCCESS' if out.success else 'no success'} after {out.steps} steps (status {out.status})")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "run",
        help="run the Push-L policy closed loop (synthetic table by default)",
        description="Run the Push-L policy in closed loop: cameras -> perception -> policy -> IK -> robot. "
        "With no options: one synthetic episode (seed 100000) with the shipped checkpoint.",
    )
    p.add_argument("--scene", choices=["synthetic", "real", "playback"], default="synthetic",
                   help="synthetic MuJoCo table (default), a real table (RealSense + UR5e), or a recording (dry-run robot)")
    p.add_argument("--rig", default=None, help="rig file (real / playback scenes)")
    p.add_argument("--serials", default=None, help="real scene: cam0=SERIAL,cam1=SERIAL,...")
    p.add_argument("--robot", default="dry-run", help="real scene: 'dry-run' (log only) or 'ur:HOST' (ur_rtde)")
    p.add_argument("--recording", default=None, help="playback scene: recording file (SPEC section 4)")
    p.add_argument("--episodes", type=at.positive_int(), default=None, help="number of episodes (default 1, or all init states)")
    p.add_argument("--seed", type=at.seed, default=None, help="first Push-L reset seed (default 100000)")
    p.add_argument("--init-states", default=None, help="JSON list of [u0,v0,th0,u1,v1,th1,agent_u,agent_v]")
    p.add_argument("--policy", default=None,
                   help="checkpoint .pt, 'expert' or another expert spec (expert-legacy, expert-smoothed, "
                        "expert:FIELD=VALUE,...; default: fixtures/policy/ours.pt)")
    p.add_argument("--max-steps", type=at.positive_int(), default=500)
    p.add_argument("--physics", choices=["pushl", "mujoco"], default="pushl",
                   help="block physics of the synthetic table: the training simulation (default) or MuJoCo contacts")
    p.add_argument("--cameras", default=None, help="comma-separated subset of cameras to use (e.g. to test a missing one)")
    p.add_argument("--perception", choices=["vision", "oracle"], default="vision",
                   help="synthetic: the real perception pipeline (default) or the true poses without rendering "
                   "(a diagnostic that separates bridge/policy failures from perception failures)")
    p.add_argument("--max-tip-speed", type=at.positive_float("m/s"), default=1.0,
                   help="synthetic: pusher speed limit (m/s) of the safety envelope; faster commands are clamped")
    p.add_argument("--arm", choices=["servo", "dynamic"], default="servo",
                   help="synthetic arm: exact servo tracking (default) or MuJoCo position actuators (lags ~4 mm)")
    p.add_argument("--no-shadows", action="store_true", help="synthetic: render without shadows (about 2x faster)")
    p.add_argument("--ideal-sensors", action="store_true", help="no depth / colour noise")
    p.add_argument("--perturb", action="append", type=at.perturbation, default=None, metavar="KIND@STEP[:PARAMS]",
                   help="a scripted perturbation (repeatable): KIND separate | along | squeeze | far (the paper's "
                   "four); @STEP applies it after control step STEP, @rR after the first step whose score reaches R "
                   "(0 < R < 1); PARAMS comma-separated KEY=VALUE: block=L0|L1 (default: the block nearest the "
                   "pusher; not for squeeze), mm=DIST (separate 80, along 60 (may be negative), squeeze 40), "
                   "deg=TURN (CCW, about the block's centre of gravity), x=MM,y=MM (far: world destination of the "
                   "centre of gravity; default the farthest free spot). E.g. separate@40, along@r0.5:block=L1,mm=-50, "
                   "far@60:x=-120,y=100. Synthetic: moved in the twin's physics, then seen only through the cameras; "
                   "real / playback: the loop tells the operator when to act (real, interactive: and waits for Enter). "
                   "Definitions: s2r/loop/perturbation.py")
    p.add_argument("--rrd", default=None, type=at.output_file((".rrd",), "rerun recording"),
                   help="save a rerun recording of the run (a stopped run leaves a complete file that says so)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=_run)
