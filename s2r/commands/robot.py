"""``s2r robot``: forward/inverse kinematics of the UR5e model and its URDF."""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

from s2r import argtypes as at
from s2r.commands._util import add_group, print_json
from s2r.core.errors import S2RError

#: Pusher tip offsets accepted along tool z (m): the pusher sticks out of the flange.
TCP_OFFSET = at.float_in(0.0, 0.5, lo_open=True, unit="m")


def _fmt(v: Any) -> str:
    return np.array2string(np.asarray(v), precision=5, suppress_small=True)


def cmd_fk(args: argparse.Namespace) -> int:
    from s2r.robot.kinematics import fk, pusher_fk

    from s2r.defaults import TCP_OFFSET_M

    q = np.array(args.q)
    tcp = args.tcp_offset if args.tcp_offset is not None else TCP_OFFSET_M
    T = fk(q, tcp)
    Tp = pusher_fk(q, tcp)
    if args.json:
        print_json({"q": q, "T_base_tool0": T, "pusher_base": Tp[:3, 3], "T_base_pusher": Tp})
    else:
        print(f"T_base_tool0 =\n{_fmt(T)}")
        print(f"pusher tip (base, m) = {_fmt(Tp[:3, 3])}")
    return 0


def cmd_ik(args: argparse.Namespace) -> int:
    from s2r.defaults import DEFAULT_RIG_PATH
    from s2r.robot.ik import IKConfig, solve_ik
    from transforms.rig import load_rig

    target = np.array(args.target)
    q_init = np.array(args.q_init) if args.q_init else None
    rig = None
    if args.frame == "world" or args.rig:
        rig_path = args.rig or DEFAULT_RIG_PATH
        rig = load_rig(rig_path, require_extrinsics=False)
    tcp = args.tcp_offset if args.tcp_offset is not None else (rig.tcp_offset_m if rig else None)
    cfg = IKConfig() if tcp is None else IKConfig(tcp_offset_m=tcp)
    if args.frame == "world":
        assert rig is not None
        if rig.T_world_base is None:
            raise S2RError(f"{rig.source}: no robot.T_world_base; cannot map a world target to the robot base")
        from transforms.rigid import apply, invert

        p_base = apply(invert(rig.T_world_base), target)
    else:
        p_base = target
    res = solve_ik(p_base, q_init, cfg)
    out = res.to_dict()
    out["target"] = target
    out["frame"] = args.frame
    out["target_base"] = p_base
    if args.json:
        print_json(out)
    else:
        print(f"q (rad) = {_fmt(res.q)}")
        print(f"pusher tip (base, m) = {_fmt(res.T_base_pusher[:3, 3])}; target (base) = {_fmt(p_base)}")
        print(
            f"position error {res.position_error_m * 1000:.4f} mm, {res.iterations} iterations, "
            f"{res.time_ms:.3f} ms ({res.method})"
        )
    return 0


def cmd_urdf(args: argparse.Namespace) -> int:
    from s2r.defaults import TCP_OFFSET_M
    from s2r.robot.urdf import write_urdf

    tcp = args.tcp_offset if args.tcp_offset is not None else TCP_OFFSET_M
    path = write_urdf(args.out, tcp)
    print(f"wrote {path} (tcp_offset_m = {tcp})", file=sys.stderr)
    return 0


def register(subparsers: Any) -> None:
    _, sub = add_group(subparsers, "robot", "UR5e model: forward/inverse kinematics and the URDF")

    p = sub.add_parser("fk", help="forward kinematics: T_base_tool0 and the pusher tip for joint angles")
    at.add_vector(p, "--q", n=6, what="joint angles, rad", required=True, metavar="Q",
                  help="6 joint angles in rad: q1 ... q6 or q1,...,q6 (negative values as they are: --q -1.57 ...)")
    p.add_argument("--tcp-offset", type=TCP_OFFSET, default=None, help="pusher tip offset along tool z (m; default 0.12)")
    p.add_argument("--json", action="store_true", help="print JSON (T_base_tool0, pusher_base)")
    p.set_defaults(func=cmd_fk)

    p = sub.add_parser("ik", help="inverse kinematics: joints putting the pusher tip at a point, tool down")
    at.add_vector(p, "--target", n=3, what="x, y, z in metres", required=True, metavar="X",
                  help="pusher tip in metres: X Y Z or X,Y,Z (negative values as they are: --target -0.2 -0.2 0.015)")
    p.add_argument("--frame", choices=("world", "base"), default="base", help="frame of --target (default base)")
    p.add_argument("--rig", help="rig file giving robot.T_world_base (default: the synthetic rig)")
    at.add_vector(p, "--q-init", n=6, what="joint angles, rad", metavar="Q",
                  help="current joints q1 ... q6 (rad) for a warm start")
    p.add_argument("--tcp-offset", type=TCP_OFFSET, default=None, help="pusher tip offset (m); default: rig's or 0.12")
    p.add_argument("--json", action="store_true", help="print JSON (q, position_error_m, iterations, time_ms)")
    p.set_defaults(func=cmd_ik)

    p = sub.add_parser("urdf", help="write the generated UR5e + pusher URDF")
    p.add_argument("--out", required=True, type=at.output_file(), help="output .urdf path")
    p.add_argument("--tcp-offset", type=TCP_OFFSET, default=None, help="pusher tip offset along tool z (m)")
    p.set_defaults(func=cmd_urdf)
