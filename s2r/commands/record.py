"""``s2r record``: capture a recording (SPEC section 4) from any camera source."""

from __future__ import annotations

import argparse
import sys
import time

from s2r import argtypes as at
from s2r.commands._util import print_json
from s2r.core import interrupts


def _record(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from s2r.core.errors import S2RError
    from s2r.loop.cameras import RealSenseCameras, RecordingPlayback
    from s2r.recording import RecordingWriter
    from transforms.rig import load_rig

    if args.frames < 1:
        raise S2RError(f"--frames must be at least 1, got {args.frames}")
    if not args.fps > 0:
        raise S2RError(f"--fps must be positive, got {args.fps}")
    if args.input and at.same_file(args.input, args.out):
        raise S2RError(f"--out {args.out} is the --input recording itself; choose another output file")
    rig = load_rig(args.rig) if args.rig else None
    truth = None
    if args.source == "synthetic":
        from policy.pushl.task import reset_state
        from s2r.loop.session import SessionConfig, SyntheticSession

        session = SyntheticSession(SessionConfig(policy="expert"))
        state = reset_state(args.seed)
        session.start(state)
        source = session.table
        truth = session.table
        close = session.close
    elif args.source == "realsense":
        if not args.serials:
            raise S2RError("--source realsense needs --serials cam0=SERIAL,...")
        from s2r.commands._util import parse_serials

        source = RealSenseCameras(parse_serials(args.serials), rig=rig)
        close = source.close
    else:
        if not args.input:
            raise S2RError("--source playback needs --input RECORDING")
        source = RecordingPlayback(args.input, rig)
        close = source.close
    cams = source.cameras
    if rig is not None:
        for n, c in cams.items():
            if n in rig.cameras and c.T_world_cam is None:
                c.T_world_cam = rig.cameras[n].T_world_cam
    period = 1.0 / args.fps if args.fps > 0 else 0.0
    n = 0
    t_start = time.perf_counter()
    try:
        with RecordingWriter(args.out, cams, attrs={"source": args.source}) as w:
            for i in tqdm(range(args.frames), desc="record", unit="frame", file=sys.stderr):
                interrupts.check()
                t0 = time.perf_counter()
                frame = source.capture()
                tb = tp = None
                if truth is not None:
                    tb = truth.truth_T_world_block()
                    tp = truth.scene.pusher_tip()
                w.append({k: v.color for k, v in frame.views.items()}, {k: v.depth for k, v in frame.views.items()},
                         {k: v.stamp for k, v in frame.views.items()}, truth_blocks=tb, truth_pusher=tp)
                n += 1
                if period and args.source == "realsense":
                    time.sleep(max(0.0, period - (time.perf_counter() - t0)))
    finally:
        close()
    out = {"out": str(args.out), "frames": n, "cameras": list(cams), "wall_s": time.perf_counter() - t_start}
    if args.json:
        print_json(out)
    else:
        print(f"wrote {n} frames x {len(cams)} cameras to {args.out}", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("record", help="capture a recording from cameras (synthetic, RealSense, or another recording)")
    p.add_argument("--source", choices=["synthetic", "realsense", "playback"], default="synthetic")
    p.add_argument("--out", required=True, type=at.output_file(),
                   help="output recording (HDF5, SPEC section 4); written atomically")
    p.add_argument("--frames", type=at.positive_int(), default=10)
    p.add_argument("--fps", type=at.positive_float("frames per second"), default=10.0,
                   help="capture rate for RealSense (frames per second)")
    p.add_argument("--rig", default=None, help="rig file: its T_world_cam are stored with the cameras")
    p.add_argument("--serials", default=None, help="RealSense: cam0=SERIAL,cam1=SERIAL,...")
    p.add_argument("--input", default=None, help="playback: the recording to copy frames from")
    p.add_argument("--seed", type=at.seed, default=100000, help="synthetic: Push-L reset seed of the scene")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_record)
