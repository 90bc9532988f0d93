"""``s2r synth``: the synthetic four-camera table (recordings, rig, calibration views)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from s2r import argtypes as at
from s2r.commands._util import add_group, print_json
from s2r.core import interrupts


def register(subparsers: Any) -> None:
    _, sub = add_group(subparsers, "synth", "synthetic four-camera RGB-D table in MuJoCo: recordings, rig, calibration views")

    p = sub.add_parser("record", help="render a synthetic recording (SPEC 4) with ground truth")
    p.add_argument("--out", required=True, type=at.output_file(), help="recording file to write (.h5)")
    p.add_argument("--frames", type=at.positive_int(), default=20, help="number of multi-view frames (default 20)")
    p.add_argument("--seed", type=at.seed, default=1000, help="Push-L reset seed of the initial block poses; also seeds the noise")
    p.add_argument("--rig-out", default=None, type=at.output_file(), help="also write the true rig (YAML)")
    p.add_argument("--fps", type=at.positive_float("frames per second"), default=10.0,
                   help="frame rate of the stamps (default 10)")
    p.add_argument("--motion-mm", type=at.nonneg_float("mm"), default=3.0,
                   help="RMS block step between frames (mm, default 3; 0 = static)")
    p.add_argument("--motion-deg", type=at.nonneg_float("degrees"), default=1.5,
                   help="RMS block yaw step between frames (deg, default 1.5)")
    p.add_argument("--no-robot", action="store_true", help="leave the arm out (a free pusher cylinder stands in)")
    p.add_argument("--ideal", action="store_true", help="no sensor noise (depth only quantised to 1 mm)")
    p.add_argument("--subpixel", type=at.nonneg_float("pixels"), default=0.08, help="D415 subpixel disparity noise (default 0.08)")
    p.add_argument("--vary-lighting", action="store_true", help="random lighting (seeded)")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("rig", help="write the true rig of the synthetic scene (YAML)")
    p.add_argument("--out", required=True, type=at.output_file(), help="rig file to write")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=cmd_rig)

    p = sub.add_parser("calib", help="render ChArUco board views per camera with ground truth")
    p.add_argument("--out", required=True, type=at.output_dir,
                   help="output folder (PNG per camera and view, truth.yaml, rig.yaml); built in a temporary folder "
                        "beside it and renamed when complete")
    p.add_argument("--views", type=at.int_in(1, 1000, "a number of views"), default=8,
                   help="number of board poses (default 8)")
    p.add_argument("--seed", type=at.seed, default=0, help="seed of the board poses")
    p.add_argument("--board", default=None, help="board spec (calib.boards), default charuco:7x5:0.04:0.03:DICT_5X5_100")
    p.add_argument("--held", action="store_true", help="board held by the flange (arm posed by IK) instead of free poses")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=cmd_calib)


def _check_positive(name: str, value: float) -> None:
    from s2r.core.errors import ConfigError

    if value <= 0:
        raise ConfigError(f"--{name} must be positive, got {value}")


def cmd_record(args: argparse.Namespace) -> int:
    import math

    import numpy as np
    from tqdm import tqdm

    from s2r.recording import RecordingWriter
    from s2r.scene.config import LightingConfig, SceneConfig
    from s2r.scene.depth_model import ColorNoiseConfig, DepthNoiseConfig, SensorConfig
    from s2r.scene.episode import initial_poses, pusher_height, random_motion
    from s2r.scene.scene import SynthScene
    from s2r.scene.twin import pusher_down_T, solve_ik
    from transforms.blocks import BLOCK_NAMES
    from transforms.rig import save_rig

    _check_positive("frames", args.frames)
    _check_positive("fps", args.fps)
    rng = np.random.default_rng(args.seed)
    cfg = SceneConfig(robot=not args.no_robot)
    if args.vary_lighting:
        cfg = cfg.with_(lighting=LightingConfig.varied(rng))
    scene = SynthScene(cfg)
    sensor = SensorConfig.ideal() if args.ideal else SensorConfig(DepthNoiseConfig(subpixel=args.subpixel), ColorNoiseConfig())
    mp = cfg.mapping
    poses, pusher_xy = initial_poses(args.seed, mp)
    rig = scene.rig()
    q = None
    with RecordingWriter(args.out, rig.cameras, attrs={"source": "s2r synth record", "seed": int(args.seed)}) as w:
        for i in tqdm(range(args.frames), desc="synth record", unit="frame", file=sys.stderr):
            interrupts.check()
            if i > 0 and args.motion_mm > 0:
                poses, pusher_xy = random_motion(rng, poses, pusher_xy, mp.scale, args.motion_mm / 1000.0,
                                                 math.radians(args.motion_deg))
            for n in BLOCK_NAMES:
                scene.set_block_pose2d(n, poses[n])
            z = pusher_height(pusher_xy, poses, mp.scale, mp.push_height)
            tip = np.array([pusher_xy[0], pusher_xy[1], z])
            if cfg.robot:
                q, _ = solve_ik(scene, pusher_down_T(tip), q0=q)
                scene.set_arm_q(q)
            else:
                scene.set_pusher(tip)
            scene.forward()
            colors, depths = scene.capture(rng, sensor)
            truth = scene.truth()
            w.append(colors, depths, i / args.fps, truth["blocks"], truth["pusher"])
    if args.rig_out:
        save_rig(rig, args.rig_out)
    scene.close()
    summary = {"out": args.out, "frames": args.frames, "cameras": list(rig.cameras), "seed": args.seed,
               "rig_out": args.rig_out}
    if args.json:
        print_json(summary)
    else:
        print(f"wrote {args.frames} frames x {len(rig.cameras)} cameras to {args.out}", file=sys.stderr)
    return 0


def cmd_rig(args: argparse.Namespace) -> int:
    from s2r.scene.config import SceneConfig
    from s2r.scene.scene import SynthScene
    from transforms.rig import save_rig

    scene = SynthScene(SceneConfig(robot=False))
    rig = scene.rig()
    save_rig(rig, args.out)
    if args.json:
        print_json({"out": args.out, "cameras": list(rig.cameras)})
    else:
        print(f"wrote the synthetic rig ({len(rig.cameras)} cameras) to {args.out}", file=sys.stderr)
    return 0


def cmd_calib(args: argparse.Namespace) -> int:
    from s2r.scene.board import write_calib_dataset

    from calib.boards import parse_board_spec

    _check_positive("views", args.views)
    if args.board:
        parse_board_spec(args.board)  # a bad spec is refused before the scene is built
    summary = write_calib_dataset(args.out, args.views, args.seed, args.board, "tool0" if args.held else "free")
    if args.json:
        print_json(summary)
    else:
        print(f"wrote {summary['views']} views x 4 cameras to {args.out} (truth.yaml, rig.yaml); calibrate with "
              f"`s2r calibrate extrinsics --captures {args.out}` (its board placement is read from truth.yaml)",
              file=sys.stderr)
    return 0
