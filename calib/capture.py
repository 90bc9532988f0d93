"""Calibration captures on disk: which image of which camera belongs to which board pose.

Two layouts are read:

1. a manifest ``DIR/capture.yaml`` (or the ``truth.yaml`` of ``s2r synth calib``, of which
   only the inputs are used: never the ground truth)::

       board: {spec: "charuco:7x5:0.04:0.03:DICT_5X5_100"}      # optional
       views:
         - images: {cam0: cam0/view_000.png, cam1: ...}
           depth: {cam0: cam0/view_000_depth.png}               # optional, uint16 PNG
           T_base_tool0: 4x4                                    # optional (robot poses)
       cameras: {cam0: {depth_scale: 0.001}}                    # optional

2. plain folders ``DIR/<camera>/<stem>.png|jpg`` — images with the same stem in different
   camera folders are one board pose (sorted by stem); ``<stem>_depth.png`` is its depth;
   robot poses, if any, in ``DIR/robot_poses.yaml`` as ``{stem: 4x4}`` (T_base_tool0).

A single folder of images (no camera sub-folders) is one camera named after the folder.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from s2r.core.errors import ConfigError

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass
class Capture:
    """Image paths per camera and board pose (None where a camera has no image)."""

    root: Path
    cameras: list[str]
    stems: list[str]
    images: dict[str, list[Path | None]]
    depth: dict[str, list[Path | None]] = field(default_factory=dict)
    depth_scale: dict[str, float] = field(default_factory=dict)
    T_base_tool0: list[NDArray[np.float64] | None] | None = None
    board_spec: str | None = None

    @property
    def n_views(self) -> int:
        return len(self.stems)


def _is_image(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in IMAGE_EXTS and not p.stem.endswith("_depth")


def _T(v: Any, where: str) -> NDArray[np.float64]:
    from transforms.rigid import rigid_problem

    try:
        T = np.asarray(v, float)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: not a 4x4 matrix") from None
    problem = rigid_problem(T, tol=1e-5) if T.shape == (4, 4) else f"has shape {T.shape}, expected (4, 4)"
    if problem:
        raise ConfigError(f"{where}: {problem}")
    return T


def _from_manifest(root: Path, mf: Path) -> Capture:
    try:
        doc = yaml.safe_load(mf.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"{mf}: not valid YAML ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("views"), list) or not doc["views"]:
        raise ConfigError(f"{mf}: expected a mapping with a non-empty list 'views' of {{images: {{camera: file}}}}")
    views = doc["views"]
    cams: list[str] = []
    for k, v in enumerate(views):
        if not isinstance(v, dict) or not isinstance(v.get("images"), dict):
            raise ConfigError(f"{mf}: views[{k}] needs 'images: {{camera: relative path}}'")
        for c in v["images"]:
            if str(c) not in cams:
                cams.append(str(c))
    images = {c: [(root / v["images"][c]) if v["images"].get(c) else None for v in views] for c in cams}
    depth = {c: [(root / v["depth"][c]) if isinstance(v.get("depth"), dict) and v["depth"].get(c) else None
                 for v in views] for c in cams}
    robot = None
    if any("T_base_tool0" in v for v in views):
        robot = [(_T(v["T_base_tool0"], f"{mf}: views[{k}].T_base_tool0") if v.get("T_base_tool0") is not None
                  else None) for k, v in enumerate(views)]
    scales = {}
    for c, cd in (doc.get("cameras") or {}).items():
        if isinstance(cd, dict) and "depth_scale" in cd:
            scales[str(c)] = float(cd["depth_scale"])
    spec = (doc.get("board") or {}).get("spec") if isinstance(doc.get("board"), dict) else None
    stems = [str(v.get("index", k)) for k, v in enumerate(views)]
    return Capture(root, cams, stems, images, depth, scales, robot, spec)


def load_capture(path: str | os.PathLike) -> Capture:
    """Read a capture directory (see module doc). Errors name the folder and what was expected."""
    root = Path(path)
    if not root.is_dir():
        raise ConfigError(f"capture folder {root} does not exist")
    for name in ("capture.yaml", "truth.yaml"):
        if (root / name).is_file():
            return _from_manifest(root, root / name)
    subdirs = sorted(d for d in root.iterdir() if d.is_dir() and any(_is_image(p) for p in d.iterdir()))
    if not subdirs:
        files = sorted(p for p in root.iterdir() if _is_image(p))
        if not files:
            raise ConfigError(f"{root}: no images found (expected <camera>/<name>.png folders, images, or capture.yaml)")
        cam = root.name or "camera"
        return Capture(root, [cam], [p.stem for p in files], {cam: list(files)},
                       {cam: [p.with_name(p.stem + "_depth.png") if p.with_name(p.stem + "_depth.png").is_file() else None
                              for p in files]})
    cams = [d.name for d in subdirs]
    by_cam = {d.name: {p.stem: p for p in d.iterdir() if _is_image(p)} for d in subdirs}
    stems = sorted(set().union(*[set(v) for v in by_cam.values()]))
    images = {c: [by_cam[c].get(s) for s in stems] for c in cams}
    depth = {c: [(root / c / f"{s}_depth.png") if (root / c / f"{s}_depth.png").is_file() else None for s in stems]
             for c in cams}
    robot = None
    rp = root / "robot_poses.yaml"
    if rp.is_file():
        d = yaml.safe_load(rp.read_text(encoding="utf-8")) or {}
        if not isinstance(d, dict):
            raise ConfigError(f"{rp}: expected a mapping {{image stem: 4x4 T_base_tool0}}")
        robot = [(_T(d[s], f"{rp}: {s}") if s in d else None) for s in stems]
    return Capture(root, cams, stems, images, depth, {}, robot, None)


def read_depth(path: Path) -> NDArray[np.uint16]:
    """Read a uint16 depth PNG; raise ConfigError naming the file."""
    import cv2

    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None or d.ndim != 2 or d.dtype != np.uint16:
        raise ConfigError(f"{path}: cannot read a 16-bit single-channel depth image")
    return d
