"""Per-camera intrinsics files: ROS ``camera_info`` YAML and OpenCV FileStorage YAML.

ROS keys: image_width, image_height, camera_name, camera_matrix{rows, cols, data},
distortion_model (plumb_bob), distortion_coefficients, rectification_matrix,
projection_matrix. OpenCV: ``%YAML:1.0`` with ``!!opencv-matrix`` nodes, written and read
with ``cv2.FileStorage`` (PyYAML cannot parse it): image_width, image_height,
camera_matrix, distortion_coefficients, and, when known, depth_scale and T_world_cam.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import yaml

from s2r.core.atomic import atomic_path, write_text_atomic
from s2r.core.errors import ConfigError
from transforms.rig import CameraModel
from s2r.core.yaml_file import load_yaml


def _validated(cam: CameraModel, where: str) -> CameraModel:
    """The camera checked as a rig entry would be (finite positive fx/fy, finite dist, sizes,
    rigid T_world_cam); errors name ``where`` (the file) and the field."""
    from transforms.rig import camera_from_dict

    d = cam.to_dict()
    d["K"] = np.asarray(cam.K, dtype=float).tolist()
    d["dist"] = np.asarray(cam.dist, dtype=float).reshape(-1).tolist()
    out = camera_from_dict(cam.name, d, where)
    if not np.all(np.isfinite(out.dist)):
        raise ConfigError(f"{where}.dist: contains NaN or inf")
    return out


def _mat(rows: int, cols: int, data: list[float]) -> dict:
    return {"rows": rows, "cols": cols, "data": [float(v) for v in data]}


def save_ros_camera_info(cam: CameraModel, path: str | os.PathLike) -> None:
    """Write a ROS ``camera_info`` YAML (plumb_bob = OpenCV k1 k2 p1 p2 k3)."""
    K = np.asarray(cam.K, float)
    P = np.hstack([K, np.zeros((3, 1))])
    doc = {
        "image_width": int(cam.width),
        "image_height": int(cam.height),
        "camera_name": cam.name,
        "camera_matrix": _mat(3, 3, K.ravel().tolist()),
        "distortion_model": "plumb_bob",
        "distortion_coefficients": _mat(1, 5, np.asarray(cam.dist, float).ravel().tolist()),
        "rectification_matrix": _mat(3, 3, np.eye(3).ravel().tolist()),
        "projection_matrix": _mat(3, 4, P.ravel().tolist()),
    }
    write_text_atomic(path, yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))


def load_ros_camera_info(path: str | os.PathLike, name: str | None = None) -> CameraModel:
    """Read a ROS ``camera_info`` YAML into a :class:`CameraModel` (no extrinsics)."""
    p = Path(path)
    d = load_yaml(p, "camera_info file", hint="; an OpenCV FileStorage file needs --format opencv")
    if not isinstance(d, dict):
        raise ConfigError(f"{p}: expected a ROS camera_info mapping")
    for k in ("image_width", "image_height", "camera_matrix"):
        if k not in d:
            raise ConfigError(f"{p}: missing field '{k}' (ROS camera_info)")
    try:
        K = np.asarray(d["camera_matrix"]["data"], float).reshape(3, 3)
        dist = np.asarray((d.get("distortion_coefficients") or {}).get("data", [0] * 5), float).ravel()
    except (KeyError, TypeError, ValueError):
        raise ConfigError(f"{p}: camera_matrix.data must hold 9 numbers, distortion_coefficients.data 5") from None
    model = d.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "rational_polynomial") or dist.size < 5:
        if not (dist.size == 0 or np.all(dist == 0)):
            raise ConfigError(f"{p}: distortion_model '{model}' with {dist.size} coefficients is not supported "
                              "(expected plumb_bob: k1 k2 p1 p2 k3)")
    dist5 = np.zeros(5)
    dist5[: min(5, dist.size)] = dist[:5]
    try:
        w, h = int(d["image_width"]), int(d["image_height"])
    except (TypeError, ValueError):
        raise ConfigError(f"{p}: image_width and image_height must be integers, got "
                          f"{d['image_width']!r} x {d['image_height']!r}") from None
    return _validated(CameraModel(name or str(d.get("camera_name") or p.stem), w, h, K, dist5), str(p))


def save_opencv_yaml(cam: CameraModel, path: str | os.PathLike) -> None:
    """Write an OpenCV FileStorage YAML (``cv2.FileStorage``)."""
    with atomic_path(path, suffix=".yaml") as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        fs.write("camera_name", cam.name)
        fs.write("image_width", int(cam.width))
        fs.write("image_height", int(cam.height))
        fs.write("camera_matrix", np.asarray(cam.K, np.float64))
        fs.write("distortion_coefficients", np.asarray(cam.dist, np.float64).reshape(1, 5))
        fs.write("depth_scale", float(cam.depth_scale))
        if cam.T_world_cam is not None:
            fs.write("T_world_cam", np.asarray(cam.T_world_cam, np.float64))
        fs.release()


def load_opencv_yaml(path: str | os.PathLike, name: str | None = None) -> CameraModel:
    """Read an OpenCV FileStorage YAML (keys camera_matrix, distortion_coefficients, image_width,
    image_height; optional depth_scale, T_world_cam)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: OpenCV calibration file does not exist")
    try:
        head = p.read_bytes()[:64].lstrip()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot be read ({exc.strerror})") from None
    if not (head.startswith(b"%YAML") or head.startswith(b"<?xml") or head.startswith(b"{")):
        raise ConfigError(f"{p}: not an OpenCV FileStorage file (expected it to start with %YAML:1.0); "
                          "a ROS camera_info file needs --format ros")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except cv2.error:
        raise ConfigError(f"{p}: not an OpenCV FileStorage file") from None
    if not fs.isOpened():
        raise ConfigError(f"{p}: not an OpenCV FileStorage file")
    try:
        K = fs.getNode("camera_matrix").mat()
        if K is None or K.shape != (3, 3):
            raise ConfigError(f"{p}: missing or malformed 'camera_matrix' (3x3 !!opencv-matrix)")
        D = fs.getNode("distortion_coefficients").mat()
        dist = np.zeros(5)
        if D is not None:
            dd = np.asarray(D, float).ravel()
            dist[: min(5, dd.size)] = dd[:5]
        w, h = int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real())
        if w <= 0 or h <= 0:
            raise ConfigError(f"{p}: missing 'image_width' / 'image_height'")
        ds_node = fs.getNode("depth_scale")
        ds = float(ds_node.real()) if not ds_node.empty() and ds_node.real() > 0 else 0.001
        T = fs.getNode("T_world_cam").mat()
        nm = fs.getNode("camera_name")
        cname = name or (nm.string() if not nm.empty() and nm.string() else p.stem)
    except cv2.error as exc:
        raise ConfigError(f"{p}: malformed OpenCV FileStorage file ({' '.join(str(exc).split())[:200]})") from None
    finally:
        fs.release()
    return _validated(CameraModel(cname, w, h, np.asarray(K, float), dist, ds,
                                  None if T is None else np.asarray(T, float)), str(p))
