"""Synthetic ChArUco calibration views with ground truth.

Board frame ``board`` (the convention of :mod:`calib.boards`, i.e. OpenCV's board
object points): origin at the outer corner of the first square of the ChArUco
pattern (OpenCV ``CharucoBoard`` object point (0, 0, 0); corner id ``k`` lies at
``BoardSpec.object_points()[k]``), x along the squares' first index (the image columns
of ``board.generateImage``), y along the second (image rows), z = x cross y pointing
INTO the printed face (away from a viewer who sees the pattern). The printed face is
the plane z = 0; the plate's backing occupies z in [0, thickness]. A board lying
face-up on the table is ``T_world_board = make_T(diag(1, -1, -1), t)`` with
``t_z = thickness``.

Mounts: ``free`` (a mocap body placed at any ``T_world_board``) or ``tool0`` (held by the
flange at ``T_tool0_board``; default :func:`s2r.scene.build.default_T_tool0_board`:
board centred on the tool axis, printed face 2 mm beyond the pusher tip, facing +tool z,
board x = tool x, board y = -tool y). Ground truth is read from the rendered model
(``SynthScene.board_pose``), so it holds exactly for every view.

Dataset written by :func:`write_calib_dataset` (``s2r synth calib``)::

    DIR/truth.yaml         format: s2r.synth_calib, version: 1, board {spec, mount,
                           thickness_m, T_tool0_board?}, cameras {name: {width, height, K,
                           dist, depth_scale, T_world_cam}}, robot {T_world_base},
                           views: [{index, T_world_board, images {cam: relpath},
                           corners_in_view {cam: n}, q?, T_base_tool0?}]
    DIR/rig.yaml           the true rig (``transforms.rig`` format)
    DIR/<cam>/view_<k>.png the colour images (RGB PNG)
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from transforms.rig import CameraModel, save_rig
from transforms.rigid import as_matrix_list, invert
from s2r.core import interrupts
from s2r.core.yaml_file import load_yaml

CALIB_FORMAT = "s2r.synth_calib"
CALIB_VERSION = 1


def project_points(cam: CameraModel, p_world: NDArray) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Pinhole projection (no distortion) of world points (N, 3): pixels (N, 2) and a mask of
    points in front of the camera and inside the image."""
    T_cam_world = invert(cam.T_world_cam)
    P = np.asarray(p_world, dtype=float) @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = P[:, 2]
    uv = (P[:, :2] / np.where(np.abs(z) > 1e-12, z, 1e-12)[:, None]) * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height - 1)
    return uv, ok


def board_corners_world(spec: Any, T_world_board: NDArray) -> NDArray[np.float64]:
    """All ChArUco inner corners in world (n_corners, 3), indexed by corner id."""
    obj = spec.object_points()
    T = np.asarray(T_world_board, dtype=float)
    return obj @ T[:3, :3].T + T[:3, 3]


def _held_pose_q(scene, T_world_board: NDArray, rng: np.random.Generator) -> tuple[NDArray | None, float]:
    """IK for the flange-held board; several seeds, rejects poses with links under the table."""
    import mujoco

    from s2r.scene.scene import HOME_Q
    from s2r.scene.twin import solve_ik

    best, best_err = None, math.inf
    seeds = [HOME_Q] + [HOME_Q + rng.uniform(-1.5, 1.5, 6) for _ in range(7)]
    for q0 in seeds:
        q, err = solve_ik(scene, T_world_board, body="board", q0=q0, iters=150)
        if err > 1e-5:
            continue
        d = mujoco.MjData(scene.model)
        d.qpos[:] = scene.data.qpos
        d.qpos[scene._arm_qadr] = q
        mujoco.mj_kinematics(scene.model, d)
        arm_bodies = [scene.model.body(f"ur_{n}").id for n in ("upper_arm_link", "forearm_link", "wrist_1_link",
                                                               "wrist_2_link", "wrist_3_link", "tool0")]
        if np.min(d.xpos[arm_bodies, 2]) < 0.04:
            continue
        return q, err
    return best, best_err


def write_calib_dataset(
    out_dir: str | os.PathLike,
    views: int = 8,
    seed: int = 0,
    board_spec: str | None = None,
    mount: str = "free",
    progress: bool = True,
) -> dict[str, Any]:
    """Render ``views`` board poses for every camera; write PNGs, ``truth.yaml`` and ``rig.yaml``.

    Returns a summary ``{"views": n_written, "images": n, "out": dir, "corners_in_view": {...}}``.
    ``mount`` = ``"free"`` (board alone, no robot) or ``"tool0"`` (held by the arm; poses the
    arm cannot reach are skipped).

    The folder is built under a temporary name beside ``out_dir`` and renamed onto it when
    complete, so an interrupted run leaves no partial dataset that a calibration would take
    for a whole one. An existing ``out_dir`` is replaced only if it is empty or an earlier
    output of this function (it holds a ``truth.yaml``).
    """
    import shutil
    import tempfile

    from s2r.core.errors import ConfigError

    final = Path(out_dir)
    if final.exists() and not final.is_dir():
        raise ConfigError(f"--out {final}: exists and is not a folder")
    if final.is_dir() and any(final.iterdir()) and not (final / "truth.yaml").is_file():
        raise ConfigError(f"--out {final}: the folder exists and is not an `s2r synth calib` output "
                          "(no truth.yaml); choose a new or empty folder")
    final.parent.mkdir(parents=True, exist_ok=True)
    out = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    try:
        summary = _write_calib_dataset(out, views, seed, board_spec, mount, progress)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(out, 0o777 & ~umask)
        if final.exists():
            old = final.with_name(f".{final.name}.old-{os.getpid()}")
            os.rename(final, old)
            os.rename(out, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(out, final)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    summary["out"] = str(final)
    return summary


def _write_calib_dataset(out: Path, views: int, seed: int, board_spec: str | None, mount: str,
                         progress: bool) -> dict[str, Any]:
    import cv2
    import yaml
    from tqdm import tqdm

    from calib.boards import parse_board_spec
    from s2r.core.atomic import atomic_path, write_text_atomic
    from s2r.scene.config import BoardConfig, SceneConfig
    from s2r.scene.episode import board_view_poses
    from s2r.scene.scene import SynthScene

    rng = np.random.default_rng(seed)
    bc = BoardConfig(mount=mount) if board_spec is None else BoardConfig(spec=board_spec, mount=mount)
    bspec = parse_board_spec(bc.spec)
    held = mount == "tool0"
    cfg = SceneConfig(robot=held, board=bc)
    scene = SynthScene(cfg)
    scene.hide_blocks()
    centre = bspec.outline().mean(axis=0)
    if held:
        poses = board_view_poses(rng, views * 6, centre, xy_range_m=0.08, z_range_m=(0.18, 0.30), lying_first=False,
                                 max_tilt_rad=math.radians(30), thickness_m=bc.thickness_m)
    else:
        poses = board_view_poses(rng, views, centre, thickness_m=bc.thickness_m)
    rig = scene.rig()
    recs: list[dict[str, Any]] = []
    bar = tqdm(total=views, desc="synth calib", unit="view", disable=not progress)
    for T_target in poses:
        interrupts.check()
        if len(recs) >= views:
            break
        rec: dict[str, Any] = {"index": len(recs)}
        if held:
            q, _ = _held_pose_q(scene, T_target, rng)
            if q is None:
                continue
            scene.set_arm_q(q)
            seen = [project_points(rig.cameras[n], board_corners_world(bspec, scene.board_pose()))[1].mean()
                    for n in scene.camera_names]
            if sum(v > 0.9 for v in seen) < 2:  # keep views most of whose corners two cameras frame
                continue
            rec["q"] = [float(v) for v in q]
            rec["T_base_tool0"] = as_matrix_list(invert(cfg.resolved_T_world_base()) @ scene.T_world_tool0())
        else:
            scene.set_board_pose(T_target)
        T_wb = scene.board_pose()
        rec["T_world_board"] = as_matrix_list(T_wb)
        rec["images"], rec["corners_in_view"] = {}, {}
        corners = board_corners_world(bspec, T_wb)
        for name in scene.camera_names:
            rgb, _ = scene.render(name, depth=False)
            rel = f"{name}/view_{rec['index']:03d}.png"
            (out / name).mkdir(exist_ok=True)
            with atomic_path(out / rel, suffix=".png") as tmp:
                if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[:, :, ::-1])):
                    raise OSError(f"could not write {out / rel}")
            _, ok = project_points(rig.cameras[name], corners)
            rec["images"][name] = rel
            rec["corners_in_view"][name] = int(ok.sum())
        recs.append(rec)
        bar.update(1)
    bar.close()
    scene.close()
    doc: dict[str, Any] = {
        "format": CALIB_FORMAT,
        "version": CALIB_VERSION,
        "board": {"spec": str(bspec), "mount": mount, "thickness_m": bc.thickness_m,
                  "frame": "calib.boards: origin at the outer corner of square 0, x along squares x, "
                           "y along squares y, z into the printed face (face = plane z=0)"},
        "cameras": {n: c.to_dict() for n, c in rig.cameras.items()},
        "robot": {"T_world_base": as_matrix_list(rig.T_world_base), "tcp_offset_m": rig.tcp_offset_m},
        # the placement of the reference view's board: what `calibrate extrinsics` needs to put the
        # rig in world (`--world-board-file` reads it; without a placement flag it is used directly)
        "reference_view": 0,
        "T_world_board": [list(row) for row in recs[0]["T_world_board"]] if recs else None,
        "views": recs,
    }
    if held and scene.T_tool0_board is not None:
        doc["board"]["T_tool0_board"] = as_matrix_list(scene.T_tool0_board)
    write_text_atomic(out / "truth.yaml", yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    save_rig(rig, out / "rig.yaml")
    return {"out": str(out), "views": len(recs), "images": len(recs) * len(rig.cameras),
            "corners_in_view": {n: sum(r["corners_in_view"][n] for r in recs) for n in rig.cameras}}


def load_calib_truth(path: str | os.PathLike) -> dict[str, Any]:
    """Read a ``truth.yaml`` written by :func:`write_calib_dataset` (matrices as numpy arrays)."""

    from s2r.core.errors import ConfigError

    p = Path(path)
    if p.is_dir():
        p = p / "truth.yaml"
    doc = load_yaml(p, "calibration truth")
    if not isinstance(doc, dict) or doc.get("format") != CALIB_FORMAT:
        raise ConfigError(f"{p}: field 'format' is {doc.get('format') if isinstance(doc, dict) else None!r}, expected '{CALIB_FORMAT}'")
    if doc.get("T_world_board") is not None:
        doc["T_world_board"] = np.asarray(doc["T_world_board"], dtype=float)
    for v in doc.get("views", []):
        v["T_world_board"] = np.asarray(v["T_world_board"], dtype=float)
        if "T_base_tool0" in v:
            v["T_base_tool0"] = np.asarray(v["T_base_tool0"], dtype=float)
    for c in doc.get("cameras", {}).values():
        c["K"] = np.asarray(c["K"], dtype=float)
        c["T_world_cam"] = np.asarray(c["T_world_cam"], dtype=float)
    if "T_tool0_board" in doc.get("board", {}):
        doc["board"]["T_tool0_board"] = np.asarray(doc["board"]["T_tool0_board"], dtype=float)
    doc["robot"]["T_world_base"] = np.asarray(doc["robot"]["T_world_base"], dtype=float)
    return doc
