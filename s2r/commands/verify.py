"""``s2r verify``: check that frames and calibrations are right."""

from __future__ import annotations

import argparse
import sys

from s2r import argtypes as at
from s2r.commands._util import add_group, print_json


def _transforms(args: argparse.Namespace) -> int:
    from transforms.rig import load_rig
    from transforms.rig_check import check_rig

    rig = load_rig(args.rig)
    report = check_rig(rig)
    if args.json:
        print_json({"rig": str(args.rig)} | report.to_dict())
    else:
        out = sys.stdout
        print(f"rig {args.rig}: {len(rig.cameras)} cameras, sim mapping scale {rig.sim_mapping.scale * 1000:.4g} mm/unit, "
              f"rotation {rig.sim_mapping.rotation:.4g} rad", file=out)
        for c in report.cameras:
            print("  " + c.sentence(), file=out)
        for key, e in report.roundtrip_errors_m.items():
            print(f"  round trip {key}: max error {e:.2e} m", file=out)
        for w in report.warnings:
            print(f"  warning: {w}", file=out)
        for p in report.problems:
            print(f"  FAIL: {p}", file=out)
        print(("OK" if report.ok else "FAILED") + f": max round-trip error {report.max_roundtrip_error_m:.2e} m", file=out)
    return 0 if report.ok else 1


def _rig(args: argparse.Namespace) -> int:
    from calib.boards import parse_board_spec
    from calib.verify import verify_rig
    from s2r.recording import RecordingReader
    from transforms.rig import load_rig

    rig = load_rig(args.rig)
    board = parse_board_spec(args.board) if args.board else None
    frames = args.frames
    with RecordingReader(args.recording) as reader:
        bad = [i for i in frames or [] if i >= len(reader)]
        if bad:
            from s2r.core.errors import S2RError

            raise S2RError(f"--frames {','.join(map(str, bad))}: out of range; {args.recording} has {len(reader)} "
                           f"frames (0 to {len(reader) - 1})")
        report = verify_rig(rig, reader, board, frames, plane_tol_mm=args.tol_mm, board_tol_mm=args.tol_mm)
    if args.json:
        print_json({"rig": str(args.rig), "recording": str(args.recording)} | report.to_dict())
    else:
        print(report.text())
    return 0 if report.ok else 1


def register(subparsers) -> None:
    _, sub = add_group(subparsers, "verify", "check frame transforms and calibrations")
    p = sub.add_parser("transforms", help="check every transform of a rig and run round trips")
    p.add_argument("--rig", required=True, help="rig YAML file (SPEC section 5)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_transforms)

    p = sub.add_parser("rig", help="check a calibration against fresh frames (table plane from depth, board if visible)")
    p.add_argument("--rig", required=True, help="calibrated rig YAML")
    p.add_argument("--recording", required=True, help="recording HDF5 (SPEC section 4)")
    p.add_argument("--board", help="board spec, to also check a visible board (e.g. charuco:7x5:0.04:0.03:DICT_5X5_100)")
    p.add_argument("--frames", type=at.int_list(0, None, "frame indices"),
                   help="comma-separated frame indices (default: first, middle, last)")
    p.add_argument("--tol-mm", type=at.positive_float("mm"), default=3.0, help="tolerance per camera in mm (default 3)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_rig)
