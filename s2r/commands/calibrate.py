"""``s2r calibrate``: camera intrinsics, rig extrinsics (+ depth check, robot base), file export/import."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from s2r import argtypes as at
from s2r.commands._util import add_group, print_json, to_jsonable
from s2r.core.errors import ConfigError


def _board_placement_from_file(path: str, reference_view: int):
    """``T_world_board`` from ``--world-board-file``: a YAML mapping with ``T_world_board``
    (4x4), the ``truth.yaml`` of ``s2r synth calib`` (or its folder), or a bare 4x4 list."""
    import numpy as np

    from s2r.core.yaml_file import load_yaml
    from transforms.rigid import validate_rigid

    p = Path(path)
    if p.is_dir():
        if not (p / "truth.yaml").is_file():
            raise ConfigError(f"--world-board-file {p}: a folder without truth.yaml; give a YAML file with "
                              "T_world_board (4x4)")
        p = p / "truth.yaml"
    d = load_yaml(p, "--world-board-file")
    T = None
    if isinstance(d, dict):
        T = d.get("T_world_board")
        views = d.get("views")
        if d.get("format") == "s2r.synth_calib" and isinstance(views, list):
            # the truth of `s2r synth calib`: the reference view's board
            if not 0 <= reference_view < len(views) or not isinstance(views[reference_view], dict):
                raise ConfigError(f"--world-board-file {p}: no view {reference_view} (--reference-view); "
                                  f"it has {len(views)} views")
            T = views[reference_view].get("T_world_board")
    elif isinstance(d, list):
        T = d
    if T is None:
        raise ConfigError(f"--world-board-file {p}: expected a YAML mapping with T_world_board (4x4 matrix, metres) "
                          "or the truth.yaml of `s2r synth calib`")
    try:
        A = np.asarray(T, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"--world-board-file {p}: T_world_board is not a numeric 4x4 matrix") from None
    return validate_rigid(A, name=f"--world-board-file {p}: T_world_board")


def _world_board(args: argparse.Namespace):
    """The reference board's placement in world: ``--world-board``, ``--world-board-file``, the
    truth.yaml of synthetic captures, or (with a warning) the default 0,0,0,0."""
    import sys

    import numpy as np

    from transforms.rigid import make_T, rotation_about_z

    if args.world_board is not None and args.world_board_file:
        raise ConfigError("give --world-board or --world-board-file, not both")
    if args.world_board_file:
        return _board_placement_from_file(args.world_board_file, args.reference_view)
    if args.world_board is None:
        truth = Path(args.captures) / "truth.yaml"
        if truth.is_file() and not (Path(args.captures) / "capture.yaml").is_file():
            T = _board_placement_from_file(str(truth), args.reference_view)
            print(f"calibrate extrinsics: board placement of view {args.reference_view} read from {truth} "
                  "(synthetic captures; --world-board overrides it)", file=sys.stderr)
            return T
        print("s2r: warning: no --world-board given: assuming the reference board lies face up with its "
              "square-0 corner at the world origin and its x axis along world x (--world-board=0,0,0,0); "
              "cameras are placed relative to that", file=sys.stderr)
        x, y, z, yaw = 0.0, 0.0, 0.0, 0.0
    else:
        x, y, z, yaw = args.world_board
    return make_T(rotation_about_z(math.radians(yaw)) @ np.diag([1.0, -1.0, -1.0]), [x, y, z])


def _intrinsics(args: argparse.Namespace) -> int:
    from calib.boards import parse_board_spec
    from calib.camera_io import save_opencv_yaml, save_ros_camera_info
    from calib.capture import load_capture
    from calib.intrinsics import IntrinsicsConfig, calibrate_intrinsics, load_realsense_json
    from calib.pipeline import detect_capture
    from s2r.core.atomic import write_text_atomic
    from transforms.rig import CameraModel

    if args.realsense:
        res = load_realsense_json(args.realsense)
        name = args.camera or "camera"
    else:
        if not args.images or not args.board:
            raise ConfigError("give --images DIR and --board SPEC (or --realsense FILE)")
        spec = parse_board_spec(args.board)
        cap = load_capture(args.images)
        if len(cap.cameras) > 1 and not args.camera:
            raise ConfigError(f"{args.images} holds several cameras ({', '.join(cap.cameras)}); choose one with --camera")
        name = args.camera or cap.cameras[0]
        if name not in cap.cameras:
            raise ConfigError(f"{args.images}: no camera '{name}' (found {', '.join(cap.cameras)})")
        cap.cameras = [name]
        dets, sizes = detect_capture(cap, spec, progress=not args.json)
        found = [d for d in dets[name] if d is not None]
        n_img = sum(p is not None for p in cap.images[name])
        if not found:
            raise ConfigError(f"{args.images}: the board '{spec}' was found in none of {n_img} images; check the board "
                              "spec (size, dictionary, ':legacy') and that the whole board is visible and sharp")
        cfg = IntrinsicsConfig(dist_model=args.dist_model, fix_aspect=args.fix_aspect, reject_k=args.reject_k)
        res = calibrate_intrinsics(found, sizes[name], cfg, camera=name)
        for p, d in zip(cap.images[name], dets[name]):
            if p is not None and d is None:
                res.warnings.append(f"board not found in {p}")
    out = res.to_dict()
    if args.out:
        cam = CameraModel(name, res.width, res.height, res.K, res.dist)
        fmt = args.format
        if fmt == "ros":
            save_ros_camera_info(cam, args.out)
        elif fmt == "opencv":
            save_opencv_yaml(cam, args.out)
        else:
            write_text_atomic(args.out, json.dumps(to_jsonable(out), indent=2) + "\n")
    if args.json:
        print_json(out)
    else:
        print(res.summary())
    return 0


def _load_intrinsics_args(items: list[str]) -> dict:
    from calib.camera_io import load_opencv_yaml, load_ros_camera_info

    out = {}
    for it in items or []:
        if "=" not in it:
            raise ConfigError(f"--intrinsics '{it}': expected CAMERA=FILE (ROS camera_info, OpenCV YAML or intrinsics JSON)")
        cam, f = it.split("=", 1)
        p = Path(f)
        if p.suffix.lower() == ".json":
            import numpy as np

            try:
                d = json.loads(p.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError) as exc:
                raise ConfigError(f"{p}: cannot read intrinsics JSON ({exc})") from None
            if "ppx" in d or "color" in d:
                from calib.intrinsics import intrinsics_from_realsense

                r = intrinsics_from_realsense(d, str(p))
                out[cam] = (r.K, r.dist)
            else:
                try:
                    out[cam] = (np.asarray(d["K"], float), np.asarray(d.get("dist", [0] * 5), float))
                except KeyError:
                    raise ConfigError(f"{p}: intrinsics JSON needs 'K' (from `s2r calibrate intrinsics --out`)") from None
            continue
        try:
            head = p.read_text(encoding="utf-8", errors="replace")[:20]
        except OSError:
            raise ConfigError(f"--intrinsics {cam}: file {p} does not exist") from None
        m = load_opencv_yaml(p, cam) if head.startswith("%YAML") else load_ros_camera_info(p, cam)
        out[cam] = (m.K, m.dist)
    return out


def _extrinsics(args: argparse.Namespace) -> int:
    from calib.boards import parse_board_spec
    from calib.capture import load_capture
    from calib.extrinsics import ExtrinsicsConfig
    from calib.pipeline import RigCalibConfig, calibrate_rig
    from s2r.core.atomic import write_text_atomic
    from transforms.rig import load_rig, save_rig

    T_world_board = _world_board(args)  # before any work: a bad placement is refused at once
    cap = load_capture(args.captures)
    spec_text = args.board or cap.board_spec
    if not spec_text:
        raise ConfigError("give --board SPEC (e.g. charuco:7x5:0.04:0.03:DICT_5X5_100)")
    spec = parse_board_spec(spec_text)
    base = load_rig(args.rig, require_extrinsics=False) if args.rig else None
    intr = {}
    if base is not None and not args.rig_intrinsics_unknown:
        intr = {n: (c.K, c.dist) for n, c in base.cameras.items() if n in cap.cameras}
    intr.update(_load_intrinsics_args(args.intrinsics))
    cfg = RigCalibConfig(spec, T_world_board, args.reference_view, intr, free_intrinsics=args.free_intrinsics,
                         extrinsics=ExtrinsicsConfig(loss=args.loss), progress=not args.json)
    rig, report, text = calibrate_rig(cap, cfg, base)
    if args.out:
        save_rig(rig, args.out)
        report["rig"] = str(args.out)
    if args.report:
        write_text_atomic(args.report, json.dumps(to_jsonable(report), indent=2) + "\n")
        write_text_atomic(Path(args.report).with_suffix(".txt"), text + "\n")
    if args.json:
        print_json(report)
    else:
        print(text)
        if args.out:
            print(f"wrote {args.out}")
    return 0


def _export(args: argparse.Namespace) -> int:
    from calib.camera_io import save_opencv_yaml, save_ros_camera_info
    from transforms.rig import load_rig

    rig = load_rig(args.rig, require_extrinsics=False)
    out = Path(args.out)
    written = []
    for name, cam in rig.cameras.items():
        p = out / (f"{name}.yaml" if args.format == "ros" else f"{name}_opencv.yaml")
        (save_ros_camera_info if args.format == "ros" else save_opencv_yaml)(cam, p)
        written.append(str(p))
    if args.json:
        print_json({"written": written})
    else:
        print("\n".join(f"wrote {w}" for w in written))
    return 0


def _import(args: argparse.Namespace) -> int:
    from calib.camera_io import load_opencv_yaml, load_ros_camera_info
    from calib.intrinsics import load_realsense_json
    from transforms.rig import CameraModel, Rig, load_rig, save_rig

    base = load_rig(args.rig, require_extrinsics=False) if args.rig else None
    cams = dict(base.cameras) if base is not None else {}
    for it in args.files:
        if "=" not in it:
            raise ConfigError(f"'{it}': expected CAMERA=FILE")
        name, f = it.split("=", 1)
        if args.format == "ros":
            m = load_ros_camera_info(f, name)
        elif args.format == "opencv":
            m = load_opencv_yaml(f, name)
        else:
            r = load_realsense_json(f)
            m = CameraModel(name, r.width, r.height, r.K, r.dist)
        old = cams.get(name)
        if old is not None:
            m.T_world_cam = m.T_world_cam if m.T_world_cam is not None else old.T_world_cam
            m.depth_scale = old.depth_scale if args.format != "opencv" else m.depth_scale
        cams[name] = m
    rig = base or Rig(cameras={})
    rig.cameras = cams
    save_rig(rig, args.out)
    if args.json:
        print_json({"rig": args.out, "cameras": list(cams)})
    else:
        print(f"wrote {args.out} ({len(cams)} cameras)")
    return 0


def register(subparsers) -> None:
    _, sub = add_group(subparsers, "calibrate", "calibrate cameras (intrinsics, extrinsics, depth) and the robot base")
    board_help = ("board SPEC: charuco:SXxSY:SQUARE_M:MARKER_M:DICT[:legacy] (e.g. charuco:7x5:0.04:0.03:DICT_5X5_100) "
                  "or chessboard:NXxNY:SQUARE_M (inner corners, e.g. chessboard:9x6:0.025)")
    p = sub.add_parser("intrinsics", help="intrinsics from board images (or import RealSense factory intrinsics)")
    p.add_argument("--images", help="folder of images of one camera (or <camera>/ sub-folders with --camera)")
    p.add_argument("--board", help=board_help)
    p.add_argument("--camera", help="camera sub-folder / name")
    p.add_argument("--realsense", help="JSON of pyrealsense2 intrinsics (width height ppx ppy fx fy model coeffs)")
    p.add_argument("--dist-model", default="k1k2p1p2", choices=["none", "k1", "k1k2", "k1k2p1p2", "full"])
    p.add_argument("--fix-aspect", action="store_true", help="estimate one focal length (fx = fy)")
    p.add_argument("--reject-k", type=at.positive_float(), default=3.0, help="drop views with RMS > K x median (default 3)")
    p.add_argument("--out", type=at.output_file(), help="write the result (JSON, or --format ros|opencv YAML)")
    p.add_argument("--format", default="json", choices=["json", "ros", "opencv"])
    p.add_argument("--json", action="store_true", help="print JSON (fx, fy, cx, cy, dist, rms_px, views_used, ...)")
    p.set_defaults(func=_intrinsics)

    p = sub.add_parser("extrinsics", help="all cameras in world by bundle adjustment (+ depth check, robot base)")
    p.add_argument("--captures", required=True, help="capture folder (<camera>/<view>.png or capture.yaml)")
    p.add_argument("--board", help=board_help + " (default: the capture's manifest)")
    p.add_argument("--world-board", default=None, type=at.float_list(4, "numbers X,Y,Z,YAW_DEG (metres, degrees)"),
                   help="reference board (face up on the table) X,Y,Z,YAW_DEG: position of its frame origin (corner of "
                        "square 0) in world, metres; yaw of board x about world z, degrees (default: the truth.yaml "
                        "of synthetic captures, else 0,0,0,0 with a warning); negative values as they are: "
                        "--world-board -0.1,0.2,0,90")
    p.add_argument("--world-board-file",
                   help="YAML with T_world_board (4x4) of the reference view instead, e.g. the truth.yaml of "
                        "`s2r synth calib`")
    p.add_argument("--reference-view", type=at.nonneg_int(), default=0,
                   help="index of the view with the board at the known placement")
    p.add_argument("--rig", help="rig file with known intrinsics, depth scales, robot/sim keys to keep")
    p.add_argument("--rig-intrinsics-unknown", action="store_true", help="ignore the intrinsics of --rig")
    p.add_argument("--intrinsics", nargs="*", default=[], metavar="CAM=FILE",
                   help="known intrinsics per camera (ROS camera_info / OpenCV YAML / JSON from `calibrate intrinsics`)")
    p.add_argument("--free-intrinsics", action="store_true", help="refine fx fy cx cy in the bundle adjustment")
    p.add_argument("--loss", default="soft_l1", choices=["linear", "soft_l1", "huber", "cauchy"])
    p.add_argument("--out", type=at.output_file(), help="write the calibrated rig YAML (SPEC section 5)")
    p.add_argument("--report", type=at.output_file(), help="write the report JSON (and a .txt beside it)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_extrinsics)

    p = sub.add_parser("export", help="write each camera of a rig as ROS camera_info or OpenCV YAML")
    p.add_argument("--rig", required=True)
    p.add_argument("--format", default="ros", choices=["ros", "opencv"])
    p.add_argument("--out", required=True, type=at.output_dir, help="output folder")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_export)

    p = sub.add_parser("import", help="build or update a rig from per-camera intrinsics files")
    p.add_argument("files", nargs="+", metavar="CAM=FILE")
    p.add_argument("--format", default="ros", choices=["ros", "opencv", "realsense"])
    p.add_argument("--rig", help="rig to update (extrinsics and other keys kept)")
    p.add_argument("--out", required=True, type=at.output_file())
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_import)
