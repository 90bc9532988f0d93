"""End-to-end rig calibration: detect -> intrinsics -> bundle adjustment -> depth -> robot base -> rig.

:func:`calibrate_rig` takes a :class:`calib.capture.Capture` (images of a board in several
poses seen by several cameras; pose ``reference_view`` lies on the table at the known
``T_world_board_ref`` and defines ``world``) and returns the calibrated
:class:`transforms.rig.Rig` (with a ``calibration`` report key) and a JSON-ready report.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from calib.boards import BoardDetector, BoardSpec, Detection, read_image
from calib.capture import Capture, read_depth
from calib.depth_check import check_depth_plane, polygon_mask
from calib.extrinsics import ExtrinsicsConfig, ExtrinsicsResult, calibrate_extrinsics, locate_board
from calib.geometry import project_points
from calib.handeye import HandEyeConfig, HandEyeResult, calibrate_robot_base
from calib.intrinsics import IntrinsicsConfig, IntrinsicsResult, calibrate_intrinsics
from s2r.core import interrupts
from s2r.core.errors import S2RError
from transforms.rig import CameraModel, Rig
from transforms.rigid import apply, invert


@dataclass
class RigCalibConfig:
    """What :func:`calibrate_rig` needs besides the images.

    intrinsics: known (K, dist) per camera; cameras without an entry are calibrated from
    the capture (and then refined in the bundle adjustment). free_intrinsics: refine every
    camera's intrinsics in the bundle adjustment even when given.
    """

    board: BoardSpec
    T_world_board_ref: NDArray[np.float64]
    reference_view: int = 0
    intrinsics: dict[str, tuple[NDArray, NDArray]] = field(default_factory=dict)
    depth_scale: dict[str, float] = field(default_factory=dict)
    free_intrinsics: bool = False
    extrinsics: ExtrinsicsConfig = field(default_factory=ExtrinsicsConfig)
    intrinsic_cfg: IntrinsicsConfig = field(default_factory=lambda: IntrinsicsConfig(dist_model="k1k2", min_views=3))
    handeye: HandEyeConfig = field(default_factory=HandEyeConfig)
    progress: bool = True


def detect_capture(capture: Capture, spec: BoardSpec, progress: bool = True
                   ) -> tuple[dict[str, list[Detection | None]], dict[str, tuple[int, int]]]:
    """Detect the board in every image; returns detections per camera (None = not found)
    and each camera's image size. Unreadable images raise S2RError naming the file."""
    from tqdm import tqdm

    det = BoardDetector(spec)
    out: dict[str, list[Detection | None]] = {}
    sizes: dict[str, tuple[int, int]] = {}
    total = sum(p is not None for c in capture.cameras for p in capture.images[c])
    bar = tqdm(total=total, desc="detect board", file=sys.stderr, disable=not progress, leave=False)
    for cam in capture.cameras:
        lst: list[Detection | None] = []
        for p in capture.images[cam]:
            interrupts.check()
            if p is None:
                lst.append(None)
                continue
            img = read_image(str(p))
            size = (img.shape[1], img.shape[0])
            if cam in sizes and sizes[cam] != size:
                raise S2RError(f"{p}: image is {size[0]}x{size[1]} but camera '{cam}' had "
                               f"{sizes[cam][0]}x{sizes[cam][1]} images before (one camera, one resolution)")
            sizes[cam] = size
            lst.append(det.detect(img, source=str(p)))
            bar.update(1)
        out[cam] = lst
    bar.close()
    return out, sizes


def _depth_checks(capture: Capture, spec: BoardSpec, ext: ExtrinsicsResult, scales: Mapping[str, float]
                  ) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for cam, ce in ext.cameras.items():
        paths = capture.depth.get(cam) or []
        rows = []
        for j, p in enumerate(paths):
            if p is None or j >= len(ext.T_world_board) or not np.all(np.isfinite(ext.T_world_board[j])):
                continue
            d16 = read_depth(p)
            T_cb = invert(ce.T_world_cam) @ ext.T_world_board[j]
            poly = project_points(apply(T_cb, spec.outline()), ce.K, None)
            mask = polygon_mask(poly, d16.shape[1], d16.shape[0], shrink_px=4)
            dm = d16.astype(np.float64) * scales.get(cam, 0.001)
            dm[d16 == 0] = np.nan
            r = check_depth_plane(dm, ce.K, T_cb, mask=mask, min_pixels=100)
            if r is not None:
                rows.append(r)
        if rows:
            w = np.array([r.n_pixels for r in rows], float)
            best = rows[int(np.argmax(w))]
            scale = float(np.median([r.scale for r in rows]))
            d = best.to_dict()
            d.update({"scale": scale, "views": len(rows), "flagged": bool(abs(scale - 1) > best.max_scale_error),
                      "offset_mm": float(np.median([r.offset_mm for r in rows])),
                      "plane_mm": float(np.median([r.plane_mm for r in rows])),
                      "plane_deg": float(np.median([r.plane_deg for r in rows]))})
            out[cam] = d
    return out


def calibrate_rig(capture: Capture, cfg: RigCalibConfig, base: Rig | None = None
                  ) -> tuple[Rig, dict[str, Any], str]:
    """Calibrate the rig from a capture. Returns (rig, JSON report, text report)."""
    spec = cfg.board
    if not (0 <= cfg.reference_view < capture.n_views):
        raise S2RError(f"reference view {cfg.reference_view} does not exist (the capture has {capture.n_views} views)")
    dets, sizes = detect_capture(capture, spec, cfg.progress)
    text: list[str] = []
    report: dict[str, Any] = {"board": str(spec), "views": capture.n_views, "cameras": list(capture.cameras)}
    intr: dict[str, tuple[NDArray, NDArray]] = {}
    intr_reports: dict[str, Any] = {}
    refine = cfg.free_intrinsics
    from_capture = False
    for cam in capture.cameras:
        if cam not in sizes:
            raise S2RError(f"camera '{cam}' has no readable images in {capture.root}; capture views for it")
        if cam in cfg.intrinsics:
            intr[cam] = (np.asarray(cfg.intrinsics[cam][0], float), np.asarray(cfg.intrinsics[cam][1], float))
            continue
        good = [d for d in dets[cam] if d is not None]
        if not good:
            raise S2RError(
                f"camera '{cam}' never sees the board (0 of {sum(p is not None for p in capture.images[cam])} images); "
                "check it is connected and in focus, then capture board poses inside its view"
            )
        res: IntrinsicsResult = calibrate_intrinsics(good, sizes[cam], cfg.intrinsic_cfg, camera=cam)
        intr[cam] = (res.K, res.dist)
        intr_reports[cam] = res.to_dict()
        text.append(res.summary())
        refine = from_capture = True
    report["intrinsics_initial"] = intr_reports
    ecfg = ExtrinsicsConfig(**{**cfg.extrinsics.__dict__, "refine_intrinsics": refine or cfg.extrinsics.refine_intrinsics,
                                        "refine_dist": from_capture or cfg.extrinsics.refine_dist})
    ext = calibrate_extrinsics(spec, dets, intr, cfg.T_world_board_ref, cfg.reference_view, ecfg)
    scales = {c: cfg.depth_scale.get(c, capture.depth_scale.get(c, base.cameras[c].depth_scale
                                                             if base is not None and c in base.cameras else 0.001))
              for c in capture.cameras}
    ext.depth = _depth_checks(capture, spec, ext, scales)
    for cam, d in ext.depth.items():
        if d.get("flagged"):
            ext.warnings.append(f"{cam}: depth scale {d['scale']:.4f} is off by more than 0.5% against the board plane")
    text.append(ext.summary())
    report["extrinsics"] = ext.to_dict()

    robot: HandEyeResult | None = None
    if capture.T_base_tool0 is not None and any(T is not None for T in capture.T_base_tool0):
        cams = {c: (ce.K, ce.dist, ce.T_world_cam) for c, ce in ext.cameras.items()}
        idx = [j for j, T in enumerate(capture.T_base_tool0) if T is not None]
        Twb = [locate_board({c: dets[c][j] for c in dets}, cams)[0] for j in idx]
        robot = calibrate_robot_base([capture.T_base_tool0[j] for j in idx], Twb, spec,
                                     {c: [dets[c][j] for j in idx] for c in dets}, cams, cfg.handeye)
        text.append(robot.summary())
        report["robot"] = robot.to_dict()

    cameras = {}
    for cam, ce in ext.cameras.items():
        w, h = sizes[cam]
        cameras[cam] = CameraModel(cam, w, h, ce.K, ce.dist, scales[cam], ce.T_world_cam)
    rig = Rig(cameras=cameras, source="calibration")
    if base is not None:
        rig.T_world_base, rig.tcp_offset_m = base.T_world_base, base.tcp_offset_m
        rig.sim_mapping, rig.workspace, rig.extra = base.sim_mapping, base.workspace, dict(base.extra)
    if robot is not None:
        rig.T_world_base = robot.T_world_base
    rig.extra["calibration"] = calibration_key(report)
    return rig, report, "\n".join(text)


def calibration_key(report: Mapping[str, Any]) -> dict[str, Any]:
    """The compact ``calibration`` key stored in the rig file (plain floats)."""
    ext = report.get("extrinsics", {})
    key: dict[str, Any] = {
        "board": report.get("board"),
        "rms_px": float(ext.get("rms_px", float("nan"))),
        "shape_rms_mm": float(ext.get("shape_rms_mm", float("nan"))),
        "reference_rms_mm": float(ext.get("reference_rms_mm", float("nan"))),
        "poses": int(ext.get("poses_used", 0)),
        "cameras": {c: {"rms_px": float(v["rms_px"]), "leave_one_out_mm": float(v["leave_one_out_mm"]),
                        "views": int(v["views"])} for c, v in ext.get("cameras", {}).items()},
    }
    if ext.get("depth"):
        key["depth"] = {c: {"scale": float(d["scale"]), "offset_mm": float(d["offset_mm"]), "flagged": bool(d["flagged"])}
                        for c, d in ext["depth"].items()}
    if "robot" in report:
        r = report["robot"]
        key["robot"] = {"rms_mm": float(r["rms_mm"]), "rms_px": float(r["rms_px"]) if r["rms_px"] == r["rms_px"] else None,
                        "poses": int(r["poses"])}
    key = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in key.items()}
    return key
