"""``s2r estimate``: block poses from a recording (SPEC 6); ``s2r colors``: hue ranges.

Heavy imports (open3d, rerun, h5py) happen inside the handlers.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from s2r import argtypes as at
from s2r.commands._util import print_json


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "estimate",
        help="estimate block poses in a recording -> poses file (SPEC 6)",
        description="Estimate the L blocks' poses in every frame of a recording (SPEC 4) and write a poses "
        "file (SPEC 6: /stamp, /blocks/<block>/T_world_block, pose2d, status uint8 1=found 0=lost, "
        "keypoints_sim, quality/*). Prints a summary on stderr; --json prints metrics on stdout.",
    )
    p.add_argument("recording", help="recording file (.h5, SPEC 4)")
    p.add_argument("--rig", default=None, help="rig YAML (default: the recording's T_world_cam attributes)")
    p.add_argument("--out", required=True, type=at.output_file(), help="poses file to write (.h5)")
    p.add_argument("--rrd", default=None, type=at.output_file((".rrd",), "rerun recording"),
                   help="also write a rerun recording (.rrd)")
    p.add_argument("--config", default=None, help="perception config YAML (its 'perception' key; default: the rig's)")
    p.add_argument("--registration", choices=("planar", "open3d", "kiss"), default=None,
                   help="tracking registration (default planar 4-DoF point-to-plane)")
    p.add_argument("--skip-camera", action="append", default=[], metavar="NAME",
                   help="ignore this camera (repeatable)")
    p.add_argument("--start", type=at.nonneg_int(), default=0, help="first frame (default 0)")
    p.add_argument("--stop", type=at.positive_int(), default=None, help="stop before this frame (default: all)")
    p.add_argument("--json", action="store_true", help="print metrics as JSON on stdout")
    p.set_defaults(func=cmd_estimate)

    c = subparsers.add_parser(
        "colors",
        help="propose per-block HSV hue ranges from a recording frame (YAML to paste into config)",
        description="Propose hue ranges for the blocks from a frame in which they are visible. Seeds are the "
        "default colours (transforms.blocks); with --rig only pixels that back-project into the workspace "
        "above the table count. Prints a 'perception: colors:' YAML block.",
    )
    c.add_argument("--recording", required=True, help="recording file (.h5)")
    c.add_argument("--rig", default=None, help="rig YAML (optional; restricts to workspace pixels)")
    c.add_argument("--frame", type=at.nonneg_int(), default=0, help="frame index (default 0)")
    c.add_argument("--coverage", type=at.float_in(0.0, 1.0, lo_open=True), default=0.98, help="fraction of seed pixels the window holds (default 0.98)")
    c.add_argument("--json", action="store_true", help="print JSON instead of YAML")
    c.set_defaults(func=cmd_colors)


def cmd_estimate(args: argparse.Namespace) -> int:
    from s2r.core.errors import S2RError

    for opt, path in (("--out", args.out), ("--rrd", args.rrd)):
        if path is not None and at.same_file(path, args.recording):
            raise S2RError(f"{opt} {path} is the recording itself; choose another output file")
    if args.rrd is not None and at.same_file(args.rrd, args.out):
        raise S2RError(f"--rrd {args.rrd} and --out name the same file")
    from perception.offline import estimate_recording

    m = estimate_recording(
        args.recording, args.out, rig_path=args.rig, config_path=args.config, rrd=args.rrd,
        registration=args.registration, skip_cameras=tuple(args.skip_camera), start=args.start, stop=args.stop,
    )
    ff = " ".join(f"{b} {v * 100:.1f}%" for b, v in m["found_fraction"].items())
    lines = [
        f"estimate: {m['frames']} frames -> {m['out']}",
        f"  found: {ff}",
        f"  latency: median {m['latency_ms_median']:.1f} ms, p90 {m['latency_ms_p90']:.1f} ms "
        f"(first frame {m['latency_ms_first']:.1f} ms)",
    ]
    if m.get("trans_err_mm_median") is not None:
        lines.append(
            f"  vs truth: translation median {m['trans_err_mm_median']:.2f} mm, p95 {m['trans_err_mm_p95']:.2f} mm; "
            f"yaw median {m['yaw_err_deg_median']:.3f} deg, p95 {m['yaw_err_deg_p95']:.3f} deg"
        )
    if m.get("rrd"):
        lines.append(f"  rerun: {m['rrd']}")
    print("\n".join(lines), file=sys.stderr)
    if args.json:
        print_json(m)
    return 0


def cmd_colors(args: argparse.Namespace) -> int:
    import numpy as np
    import yaml

    from perception.cloud import CameraGeometry, backproject_pixels, block_crop_bounds
    from perception.config import default_hue_range
    from perception.segment import propose_colors
    from s2r.core.errors import ConfigError
    from s2r.recording import RecordingReader
    from transforms.blocks import BLOCK_NAMES

    if not 0 < args.coverage <= 1:
        raise ConfigError(f"--coverage must be in (0, 1], got {args.coverage}")
    with RecordingReader(args.recording) as reader:
        try:
            fr = reader.frame(args.frame)
        except IndexError as exc:
            raise ConfigError(str(exc)) from None
        images = []
        if args.rig is not None:
            from perception.offline import rig_for_recording

            rig = rig_for_recording(reader, args.rig)
            lo, hi = block_crop_bounds(rig.workspace, 0.0, 0.004)
            for n, v in fr.views.items():
                g = CameraGeometry.from_camera(rig.cameras[n])
                H, W = v.depth.shape
                ys, xs = np.nonzero(v.depth)
                P = backproject_pixels(g, v.depth, ys, xs, 0.05, 10.0)
                z = v.depth[ys, xs].astype(float) * g.depth_scale
                keep_pix = (z >= 0.05) & (z <= 10.0)
                ys, xs = ys[keep_pix], xs[keep_pix]
                inside = np.all((P >= lo) & (P <= hi), axis=1)
                img = np.zeros_like(v.color)
                img[ys[inside], xs[inside]] = v.color[ys[inside], xs[inside]]
                images.append(img)
        else:
            images = [v.color for v in fr.views.values()]
    seeds = {b: default_hue_range(b) for b in BLOCK_NAMES}
    prop = propose_colors(images, seeds, coverage=args.coverage)
    colors = {b: r.to_dict() for b, (r, _) in prop.items()}
    counts = {b: n for b, (_, n) in prop.items()}
    for b, n in counts.items():
        note = "" if n >= 50 else "  (too few pixels: kept the default)"
        print(f"colors: {b}: {n} pixels{note}", file=sys.stderr)
    if args.json:
        print_json({"colors": colors, "pixels": counts, "frame": args.frame})
    else:
        sys.stdout.write(yaml.safe_dump({"perception": {"colors": colors}}, sort_keys=False, default_flow_style=None))
    return 0
