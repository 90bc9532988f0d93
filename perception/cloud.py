"""Back-projection of depth pixels to ``world`` points, cropping, fusion and filtering.

Depth images are uint16 z-depth (along the optical axis) in depth units, registered to
the colour image (SPEC 4). Points are float64 (N, 3) in ``world`` metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import cv2
import numpy as np
from numpy.typing import NDArray

from s2r.core.errors import ConfigError
from transforms.rig import CameraModel, WorkspaceBox


@dataclass
class CameraGeometry:
    """Precomputed per camera: normalised undistorted ray (x/z, y/z) per pixel and the
    optical-frame -> world transform.

    Attributes:
        name: camera name.
        rays: float32 (H, W, 2) normalised image coordinates of each pixel centre.
        R, t: rotation (3, 3) and translation (3,) of ``T_world_cam``.
        depth_scale: metres per depth unit.
        K: intrinsics (3, 3); dist: distortion (5,).
    """

    name: str
    rays: NDArray[np.float32]
    R: NDArray[np.float64]
    t: NDArray[np.float64]
    depth_scale: float
    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    width: int
    height: int

    @classmethod
    def from_camera(cls, cam: CameraModel) -> "CameraGeometry":
        if cam.T_world_cam is None:
            raise ConfigError(
                f"camera '{cam.name}': no T_world_cam (give a rig with extrinsics, or run `s2r calibrate extrinsics`)"
            )
        H, W = int(cam.height), int(cam.width)
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        pix = np.stack([u.ravel(), v.ravel()], axis=1)
        dist = np.asarray(cam.dist, dtype=np.float64).reshape(-1)
        if np.any(dist != 0):
            und = cv2.undistortPoints(pix.reshape(-1, 1, 2), cam.K, dist).reshape(-1, 2)
        else:
            und = np.column_stack([(pix[:, 0] - cam.cx) / cam.fx, (pix[:, 1] - cam.cy) / cam.fy])
        T = np.asarray(cam.T_world_cam, dtype=np.float64)
        return cls(cam.name, und.reshape(H, W, 2).astype(np.float32), T[:3, :3].copy(), T[:3, 3].copy(),
                   float(cam.depth_scale), np.asarray(cam.K, float), dist, W, H)

    def project(self, P_world: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World points (N, 3) -> pixel coordinates (N, 2) and depth z (N,) (ignores distortion
        when the camera has none; uses cv2.projectPoints otherwise)."""
        Pc = (np.asarray(P_world, float) - self.t) @ self.R
        z = Pc[:, 2]
        if np.any(self.dist != 0):
            uv, _ = cv2.projectPoints(Pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.dist)
            return uv.reshape(-1, 2), z
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.column_stack([self.K[0, 0] * Pc[:, 0] / z + self.K[0, 2], self.K[1, 1] * Pc[:, 1] / z + self.K[1, 2]])
        return uv, z


def backproject(
    geom: CameraGeometry,
    depth: NDArray[np.uint16],
    mask: NDArray[np.bool_] | None = None,
    min_depth_m: float = 0.15,
    max_depth_m: float = 3.0,
    stride: int = 1,
) -> NDArray[np.float64]:
    """World points (N, 3) of the valid-depth pixels (inside ``mask`` if given).

    Args:
        geom: the camera.
        depth: uint16 (H, W) z-depth in depth units, 0 = invalid.
        mask: optional boolean (H, W); only these pixels are back-projected.
        min_depth_m, max_depth_m: valid depth window.
        stride: take every ``stride``-th row and column (full cloud only).
    """
    if depth.shape != geom.rays.shape[:2]:
        raise ConfigError(
            f"camera '{geom.name}': depth image is {depth.shape[1]}x{depth.shape[0]}, "
            f"camera model is {geom.width}x{geom.height}"
        )
    d = depth
    rays = geom.rays
    if stride > 1:
        d = d[::stride, ::stride]
        rays = rays[::stride, ::stride]
        if mask is not None:
            mask = mask[::stride, ::stride]
    lo = int(np.ceil(min_depth_m / geom.depth_scale))
    hi = int(np.floor(max_depth_m / geom.depth_scale))
    valid = (d >= max(lo, 1)) & (d <= hi)
    if mask is not None:
        valid &= mask
    ys, xs = np.nonzero(valid)
    if len(ys) == 0:
        return np.zeros((0, 3))
    z = d[ys, xs].astype(np.float64) * geom.depth_scale
    r = rays[ys, xs].astype(np.float64)
    Pc = np.empty((len(z), 3))
    Pc[:, 0] = r[:, 0] * z
    Pc[:, 1] = r[:, 1] * z
    Pc[:, 2] = z
    return Pc @ geom.R.T + geom.t


def crop_box(points: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Points inside the axis-aligned box [lo, hi] (world metres)."""
    if len(points) == 0:
        return points
    keep = np.all((points >= lo) & (points <= hi), axis=1)
    return points[keep]


def block_crop_bounds(
    ws: WorkspaceBox, margin_m: float, z_min_m: float, z_max_m: float = float("inf")
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Crop box for block points: the workspace grown by ``margin_m`` in x / y, from
    ``z_min_m`` above the table to ``min(z_max_m, workspace top)``."""
    lo = np.array([ws.min[0] - margin_m, ws.min[1] - margin_m, max(ws.min[2], z_min_m)])
    hi = np.array([ws.max[0] + margin_m, ws.max[1] + margin_m, min(ws.max[2], z_max_m)])
    return lo, hi


def voxel_downsample(points: NDArray[np.float64], voxel_m: float) -> NDArray[np.float64]:
    """Mean of the points in each occupied voxel of edge ``voxel_m`` (numpy, no Open3D)."""
    if len(points) == 0 or voxel_m <= 0:
        return points
    keys = np.floor(points / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    lin = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    uniq, inv = np.unique(lin, return_inverse=True)
    n = len(uniq)
    counts = np.bincount(inv, minlength=n).astype(np.float64)
    out = np.empty((n, 3))
    for k in range(3):
        out[:, k] = np.bincount(inv, weights=points[:, k], minlength=n) / counts
    return out


def backproject_pixels(
    geom: CameraGeometry, depth: NDArray[np.uint16], ys: NDArray[np.intp], xs: NDArray[np.intp],
    min_depth_m: float = 0.15, max_depth_m: float = 3.0,
) -> NDArray[np.float64]:
    """World points (N, 3) of the given pixels (rows ``ys``, columns ``xs``) that have a
    valid depth in [min_depth_m, max_depth_m]."""
    z = depth[ys, xs].astype(np.float64) * geom.depth_scale
    ok = (z >= min_depth_m) & (z <= max_depth_m)
    if not ok.all():
        ys, xs, z = ys[ok], xs[ok], z[ok]
    if len(z) == 0:
        return np.zeros((0, 3))
    r = geom.rays[ys, xs]
    Pc = np.empty((len(z), 3))
    Pc[:, 0] = r[:, 0] * z
    Pc[:, 1] = r[:, 1] * z
    Pc[:, 2] = z
    return Pc @ geom.R.T + geom.t


def radius_outliers(points: NDArray[np.float64], radius_m: float, min_neighbors: int) -> NDArray[np.float64]:
    """Drop points with fewer than ``min_neighbors`` others within ``radius_m`` (scipy KD-tree)."""
    if len(points) == 0 or radius_m <= 0:
        return points
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    counts = tree.query_ball_point(points, radius_m, return_length=True)
    return points[counts > min_neighbors]


def fused_cloud(
    geoms: Mapping[str, CameraGeometry],
    depths: Mapping[str, NDArray[np.uint16]],
    colors: Mapping[str, NDArray[np.uint8]] | None = None,
    workspace: WorkspaceBox | None = None,
    voxel_m: float = 0.004,
    stride: int = 1,
    min_depth_m: float = 0.15,
    max_depth_m: float = 3.0,
) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
    """The full fused cloud of all cameras (for visualisation and the baseline):
    every valid pixel back-projected, cropped to ``workspace`` (if given) and
    voxel-downsampled with Open3D (colours averaged). Returns points (N, 3) and RGB (N, 3)."""
    import open3d as o3d

    pts, cols = [], []
    for name, g in geoms.items():
        if name not in depths:
            continue
        d = depths[name]
        if stride > 1:
            dd = d[::stride, ::stride]
        else:
            dd = d
        lo = int(np.ceil(min_depth_m / g.depth_scale))
        hi = int(np.floor(max_depth_m / g.depth_scale))
        rays = g.rays[::stride, ::stride] if stride > 1 else g.rays
        valid = (dd >= max(lo, 1)) & (dd <= hi)
        ys, xs = np.nonzero(valid)
        z = dd[ys, xs].astype(np.float64) * g.depth_scale
        r = rays[ys, xs].astype(np.float64)
        P = np.column_stack([r[:, 0] * z, r[:, 1] * z, z]) @ g.R.T + g.t
        if colors is not None and name in colors:
            c = colors[name][::stride, ::stride] if stride > 1 else colors[name]
            C = c[ys, xs]
        else:
            C = np.full((len(P), 3), 128, np.uint8)
        if workspace is not None:
            keep = workspace.contains(P)
            P, C = P[keep], C[keep]
        pts.append(P)
        cols.append(C)
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    P = np.concatenate(pts)
    C = np.concatenate(cols)
    if voxel_m > 0 and len(P):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
        pc.colors = o3d.utility.Vector3dVector(C.astype(np.float64) / 255.0)
        pc = pc.voxel_down_sample(voxel_m)
        P = np.asarray(pc.points)
        C = (np.asarray(pc.colors) * 255.0 + 0.5).astype(np.uint8)
    return P, C
