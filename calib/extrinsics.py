"""Extrinsics of a multi-camera rig from board views, and independent geometric checks.

Frames: ``world`` is defined by the *reference* board pose (a board on the table at a
known ``T_world_board_ref``); further board poses, each seen by several cameras, tie the
cameras together. Steps:

1. per (camera, pose) PnP (IPPE + LM) with the camera's intrinsics;
2. initial poses by a breadth-first walk over the camera/board-pose graph, starting at
   the reference pose (cameras that never connect raise :class:`S2RError`);
3. one joint bundle adjustment (``scipy.optimize.least_squares``, sparse Jacobian,
   robust loss) over every ``T_cam_world`` and every free ``T_world_board`` (the
   reference stays fixed: it is the gauge), optionally intrinsics (fx, fy, cx, cy [, k1 k2]);
4. checks in millimetres, not reprojection RMS alone: corners triangulated from several
   cameras vs the board's true geometry (shape), vs the known reference placement
   (absolute), and per camera a leave-one-out distance (the camera's own PnP board vs the
   board triangulated from the others).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from calib.boards import BoardSpec, Detection
from calib.geometry import (T_to_vec, kabsch, project_points, rotation_spread_deg, solve_pnp, triangulate,
                            undistort_normalized, vec_to_T)
from s2r.core.errors import S2RError
from transforms.rigid import apply, invert, rotation_angle, translation_distance


@dataclass
class ExtrinsicsConfig:
    """Options of :func:`calibrate_extrinsics`.

    refine_intrinsics: also estimate fx, fy, cx, cy per camera (and k1, k2 with ``refine_dist``).
    loss, f_scale_px: robust loss of ``least_squares`` and its inlier scale (pixels).
    min_corners: a (camera, pose) view needs this many corners.
    max_pnp_rms_px: a view whose own PnP RMS exceeds this is ignored (a misdetection).
    min_tilt_deg: with ``refine_intrinsics``, each camera's views must spread this much.
    """

    refine_intrinsics: bool = False
    refine_dist: bool = False
    loss: str = "soft_l1"
    f_scale_px: float = 1.0
    min_corners: int = 8
    max_pnp_rms_px: float = 1.5
    min_tilt_deg: float = 10.0
    max_nfev: int = 200


@dataclass
class CameraExtrinsics:
    """One camera's result: ``T_world_cam``, (possibly refined) intrinsics, and its errors."""

    name: str
    T_world_cam: NDArray[np.float64]
    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    rms_px: float
    n_views: int
    n_points: int
    loo_mm: float = float("nan")  # leave-one-out: own PnP board vs triangulated by the others (mean)
    loo_max_mm: float = float("nan")


@dataclass
class ExtrinsicsResult:
    """Rig extrinsics with evidence. ``T_world_board[j]`` for every pose index (NaN if unseen)."""

    cameras: dict[str, CameraExtrinsics]
    T_world_board: list[NDArray[np.float64]]
    reference_index: int
    rms_px: float
    shape_rms_mm: float  # triangulated corners vs board geometry (after a rigid fit), RMS
    reference_rms_mm: float  # triangulated reference-board corners vs its known placement, RMS
    n_poses_used: int
    cost_initial: float
    cost_final: float
    warnings: list[str] = field(default_factory=list)
    per_pose_shape_mm: dict[int, float] = field(default_factory=dict)
    depth: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "rms_px": self.rms_px,
            "shape_rms_mm": self.shape_rms_mm,
            "reference_rms_mm": self.reference_rms_mm,
            "reference_index": self.reference_index,
            "poses_used": self.n_poses_used,
            "cameras": {
                n: {"rms_px": c.rms_px, "views": c.n_views, "points": c.n_points,
                    "leave_one_out_mm": c.loo_mm, "leave_one_out_max_mm": c.loo_max_mm,
                    "fx": float(c.K[0, 0]), "fy": float(c.K[1, 1]), "cx": float(c.K[0, 2]), "cy": float(c.K[1, 2])}
                for n, c in self.cameras.items()
            },
            "per_pose_shape_mm": {str(k): v for k, v in self.per_pose_shape_mm.items()},
            "depth": self.depth,
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        lines = [
            f"extrinsics: {len(self.cameras)} cameras, {self.n_poses_used} board poses; "
            f"reprojection RMS {self.rms_px:.3f} px",
            f"  geometry: triangulated board shape RMS {self.shape_rms_mm:.2f} mm; "
            f"reference board (world) RMS {self.reference_rms_mm:.2f} mm",
        ]
        for n, c in self.cameras.items():
            p = c.T_world_cam[:3, 3]
            lines.append(
                f"  {n}: RMS {c.rms_px:.3f} px over {c.n_views} views; leave-one-out {c.loo_mm:.2f} mm "
                f"(max {c.loo_max_mm:.2f}); at ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m; "
                f"fx {c.K[0, 0]:.1f} fy {c.K[1, 1]:.1f}"
            )
        for cam, d in self.depth.items():
            if isinstance(d, dict) and "scale" in d:
                lines.append(f"  {cam} depth: scale {d['scale']:.4f}, offset {d['offset_mm']:+.2f} mm, "
                             f"plane {d['plane_mm']:.2f} mm / {d['plane_deg']:.2f} deg"
                             + ("  FLAGGED" if d.get("flagged") else ""))
        for w in self.warnings:
            lines.append(f"  WARNING: {w}")
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------
def _views(detections: Mapping[str, Sequence[Detection | None]], intr: Mapping[str, tuple[NDArray, NDArray]],
           cfg: ExtrinsicsConfig) -> tuple[dict[tuple[str, int], tuple[Detection, NDArray]], list[str]]:
    """PnP of every usable (camera, pose) view -> {(cam, j): (detection, T_cam_board)}."""
    out: dict[tuple[str, int], tuple[Detection, NDArray]] = {}
    warns: list[str] = []
    for cam, dets in detections.items():
        K, dist = intr[cam]
        for j, d in enumerate(dets):
            if d is None or len(d) < cfg.min_corners:
                continue
            T, rms = solve_pnp(d.object_points, d.image_points, K, dist)
            if rms > cfg.max_pnp_rms_px or T[2, 3] <= 0:
                warns.append(f"{cam} pose {j} ({d.source}): PnP RMS {rms:.2f} px, view ignored (misdetection?)")
                continue
            out[(cam, j)] = (d, T)
    return out, warns


def _initial_poses(views: dict[tuple[str, int], tuple[Detection, NDArray]], cams: list[str], n_poses: int,
                   ref: int, T_world_ref: NDArray, detections: Mapping[str, Sequence[Detection | None]]
                   ) -> tuple[dict[str, NDArray], dict[int, NDArray]]:
    T_world_cam: dict[str, NDArray] = {}
    T_world_board: dict[int, NDArray] = {ref: T_world_ref}
    changed = True
    while changed:
        changed = False
        for (cam, j), (d, T_cb) in sorted(views.items(), key=lambda kv: -len(kv[1][0])):
            if j in T_world_board and cam not in T_world_cam:
                T_world_cam[cam] = T_world_board[j] @ invert(T_cb)
                changed = True
            elif cam in T_world_cam and j not in T_world_board:
                T_world_board[j] = T_world_cam[cam] @ T_cb
                changed = True
    if not any(j == ref for (_, j) in views):
        raise S2RError(
            f"no camera sees the reference board (pose {ref}, the board at the known placement on the table "
            "that defines world); capture it again with the whole board visible to at least one camera"
        )
    for cam in cams:
        if cam in T_world_cam:
            continue
        n_seen = sum(1 for (c, _) in views if c == cam)
        n_img = len(detections.get(cam, []))
        if n_seen == 0:
            raise S2RError(
                f"camera '{cam}' never sees the board (0 usable views of {n_img} images); check that it is "
                "connected and in focus, then capture board poses inside its view (the whole board visible)"
            )
        raise S2RError(
            f"camera '{cam}' sees the board in {n_seen} views but none of them shares a board pose with a "
            "camera tied to world; capture poses where the board is seen by this camera and another at the same time"
        )
    return T_world_cam, T_world_board


def calibrate_extrinsics(
    spec: BoardSpec,
    detections: Mapping[str, Sequence[Detection | None]],
    intrinsics: Mapping[str, tuple[NDArray, NDArray]],
    T_world_board_ref: NDArray,
    reference_index: int = 0,
    config: ExtrinsicsConfig | None = None,
) -> ExtrinsicsResult:
    """Calibrate every camera's ``T_world_cam`` (and board poses) by bundle adjustment.

    Args:
        spec: the board.
        detections: per camera, one entry per board pose (None where not detected); pose
            ``j`` is the same physical board placement for all cameras.
        intrinsics: per camera (K 3x3 px, dist (5,)).
        T_world_board_ref: placement of the reference pose (metres) that defines ``world``.
        reference_index: which pose is the reference.
    """
    cfg = config or ExtrinsicsConfig()
    cams = list(detections)
    if not cams:
        raise S2RError("no cameras given")
    n_poses = max(len(v) for v in detections.values())
    for cam in cams:
        if cam not in intrinsics:
            raise S2RError(f"camera '{cam}': no intrinsics given (run `s2r calibrate intrinsics` or give a rig)")
    views, warns = _views(detections, intrinsics, cfg)
    T_wc0, T_wb0 = _initial_poses(views, cams, n_poses, reference_index, T_world_board_ref, detections)
    if cfg.refine_intrinsics:
        for cam in cams:
            Rs = [T for (c, _), (_, T) in views.items() if c == cam]
            spread = rotation_spread_deg(Rs)
            if len(Rs) < 3 or spread < cfg.min_tilt_deg:
                raise S2RError(
                    f"camera '{cam}': {len(Rs)} views with board orientations within {spread:.1f} deg "
                    f"(degenerate for free intrinsics: need >= 3 views spread >= {cfg.min_tilt_deg:g} deg); "
                    "capture the board tilted 20-45 deg about different axes, or give known intrinsics"
                )
    free_boards = sorted(j for j in T_wb0 if j != reference_index)
    bidx = {j: i for i, j in enumerate(free_boards)}
    cidx = {c: i for i, c in enumerate(cams)}
    n_int = (4 + (2 if cfg.refine_dist else 0)) if cfg.refine_intrinsics else 0
    n_c = 6 + n_int

    # observations
    keys = [k for k in views if k[1] in T_wb0]
    obs_c = np.concatenate([np.full(len(views[k][0]), cidx[k[0]]) for k in keys])
    obs_b = np.concatenate([np.full(len(views[k][0]), bidx.get(k[1], -1)) for k in keys])
    obs_X = np.concatenate([views[k][0].object_points for k in keys])
    obs_uv = np.concatenate([views[k][0].image_points for k in keys])
    N = len(obs_c)
    T_ref = np.asarray(T_world_board_ref, float)

    x0 = []
    for c in cams:
        x0.append(T_to_vec(invert(T_wc0[c])))
        if n_int:
            K, dist = intrinsics[c]
            x0.append([K[0, 0], K[1, 1], K[0, 2], K[1, 2]] + ([dist[0], dist[1]] if cfg.refine_dist else []))
    for j in free_boards:
        x0.append(T_to_vec(T_wb0[j]))
    x0 = np.concatenate([np.asarray(v, float) for v in x0])
    off_b = len(cams) * n_c
    base_dist = {c: np.asarray(intrinsics[c][1], float) for c in cams}

    def unpack(x: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray]:
        cp = x[:off_b].reshape(len(cams), n_c)
        Rc = Rotation.from_rotvec(cp[:, :3]).as_matrix()
        tc = cp[:, 3:6]
        if n_int:
            f = cp[:, 6:10]
        else:
            f = np.array([[intrinsics[c][0][0, 0], intrinsics[c][0][1, 1], intrinsics[c][0][0, 2],
                           intrinsics[c][0][1, 2]] for c in cams])
        D = np.array([base_dist[c] for c in cams])
        if n_int and cfg.refine_dist:
            D = D.copy()
            D[:, 0:2] = cp[:, 10:12]
        bp = x[off_b:].reshape(-1, 6)
        Rb = np.concatenate([Rotation.from_rotvec(bp[:, :3]).as_matrix() if len(bp) else np.zeros((0, 3, 3)),
                             T_ref[None, :3, :3]])
        tb = np.concatenate([bp[:, 3:6], T_ref[None, :3, 3]])
        return Rc, tc, f, D, Rb, tb

    def residuals(x: NDArray) -> NDArray:
        Rc, tc, f, D, Rb, tb = unpack(x)
        bi = np.where(obs_b < 0, len(Rb) - 1, obs_b)
        Xw = np.einsum("nij,nj->ni", Rb[bi], obs_X) + tb[bi]
        Xc = np.einsum("nij,nj->ni", Rc[obs_c], Xw) + tc[obs_c]
        z = np.maximum(Xc[:, 2], 1e-6)
        xn, yn = Xc[:, 0] / z, Xc[:, 1] / z
        d = D[obs_c]
        r2 = xn * xn + yn * yn
        rad = 1 + r2 * (d[:, 0] + r2 * (d[:, 1] + r2 * d[:, 4]))
        xd = xn * rad + 2 * d[:, 2] * xn * yn + d[:, 3] * (r2 + 2 * xn * xn)
        yd = yn * rad + d[:, 2] * (r2 + 2 * yn * yn) + 2 * d[:, 3] * xn * yn
        fc = f[obs_c]
        u = fc[:, 0] * xd + fc[:, 2]
        v = fc[:, 1] * yd + fc[:, 3]
        return np.concatenate([u - obs_uv[:, 0], v - obs_uv[:, 1]])

    S = lil_matrix((2 * N, len(x0)), dtype=np.int8)
    rows = np.arange(N)
    for k in range(n_c):
        S[rows, obs_c * n_c + k] = 1
        S[rows + N, obs_c * n_c + k] = 1
    m = obs_b >= 0
    for k in range(6):
        S[rows[m], off_b + obs_b[m] * 6 + k] = 1
        S[rows[m] + N, off_b + obs_b[m] * 6 + k] = 1
    r0 = residuals(x0)
    sol = least_squares(residuals, x0, jac_sparsity=S.tocsr(), loss=cfg.loss, f_scale=cfg.f_scale_px,
                        x_scale="jac", method="trf", max_nfev=cfg.max_nfev, xtol=1e-10, ftol=1e-10,
                        tr_options={"atol": 1e-10, "btol": 1e-10})
    Rc, tc, f, D, Rb, tb = unpack(sol.x)
    res = sol.fun.reshape(2, N).T
    err = np.linalg.norm(res, axis=1)

    result_cams: dict[str, CameraExtrinsics] = {}
    for c in cams:
        i = cidx[c]
        T_cw = np.eye(4)
        T_cw[:3, :3], T_cw[:3, 3] = Rc[i], tc[i]
        K = np.array([[f[i, 0], 0, f[i, 2]], [0, f[i, 1], f[i, 3]], [0, 0, 1.0]])
        sel = obs_c == i
        result_cams[c] = CameraExtrinsics(c, invert(T_cw), K, D[i].copy(), float(np.sqrt(np.mean(err[sel] ** 2))),
                                          sum(1 for k in keys if k[0] == c), int(sel.sum()))
    T_wb_all: list[NDArray] = []
    for j in range(n_poses):
        if j == reference_index:
            T_wb_all.append(T_ref.copy())
        elif j in bidx:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = Rb[bidx[j]], tb[bidx[j]]
            T_wb_all.append(T)
        else:
            T_wb_all.append(np.full((4, 4), np.nan))

    used_poses = sorted({k[1] for k in keys})
    out = ExtrinsicsResult(result_cams, T_wb_all, reference_index, float(np.sqrt(np.mean(err ** 2))),
                           float("nan"), float("nan"), len(used_poses), float(0.5 * np.sum(r0 ** 2)),
                           float(sol.cost), warns)
    geometric_checks(spec, out, views)
    for c, ce in result_cams.items():
        if ce.n_views == 1 and not any(k[1] != reference_index and k[0] == c for k in keys):
            out.warnings.append(f"{c}: tied to world by a single view only; add board poses it shares with other cameras")
    return out


# ---------------------------------------------------------------------------------------
def triangulate_view_set(spec: BoardSpec, cams: Mapping[str, CameraExtrinsics],
                         dets: Mapping[str, Detection], min_cams: int = 2) -> tuple[NDArray, NDArray]:
    """Triangulate board corners (world, metres) seen by >= ``min_cams`` cameras in one pose.
    Returns (corner ids, points (n, 3))."""
    rays: dict[int, list] = {}
    for c, d in dets.items():
        ce = cams[c]
        xy = undistort_normalized(d.image_points, ce.K, ce.dist)
        R, o = ce.T_world_cam[:3, :3], ce.T_world_cam[:3, 3]
        for cid, (x, y) in zip(d.ids, xy):
            rays.setdefault(int(cid), []).append((o, R @ np.array([x, y, 1.0])))
    ids = sorted(k for k, v in rays.items() if len(v) >= min_cams)
    pts = np.array([triangulate(rays[k]) for k in ids]).reshape(-1, 3)
    return np.asarray(ids, dtype=np.int64), pts


def geometric_checks(spec: BoardSpec, res: ExtrinsicsResult,
                     views: dict[tuple[str, int], tuple[Detection, NDArray]]) -> None:
    """Fill the millimetre checks of ``res`` (see module doc) in place."""
    obj = spec.object_points()
    poses = sorted({j for (_, j) in views})
    shape_sq: list[float] = []
    for j in poses:
        dets = {c: d for (c, jj), (d, _) in views.items() if jj == j}
        if len(dets) < 2:
            continue
        ids, pts = triangulate_view_set(spec, res.cameras, dets)
        if len(ids) < 4:
            continue
        T = kabsch(obj[ids], pts)
        e = np.linalg.norm(apply(T, obj[ids]) - pts, axis=1) * 1000
        res.per_pose_shape_mm[j] = float(np.sqrt(np.mean(e ** 2)))
        shape_sq.extend(e ** 2)
        if j == res.reference_index:
            e_ref = np.linalg.norm(apply(res.T_world_board[j], obj[ids]) - pts, axis=1) * 1000
            res.reference_rms_mm = float(np.sqrt(np.mean(e_ref ** 2)))
    if shape_sq:
        res.shape_rms_mm = float(np.sqrt(np.mean(shape_sq)))
    else:
        res.warnings.append("no board pose was seen by two cameras at once: no triangulation check possible")
    # leave-one-out per camera
    for c, ce in res.cameras.items():
        dists: list[float] = []
        for (cc, j), (d, _) in views.items():
            if cc != c:
                continue
            others = {o: dd for (o, jj), (dd, _) in views.items() if jj == j and o != c}
            if len(others) < 2:
                continue
            ids, pts = triangulate_view_set(spec, res.cameras, others)
            common = np.intersect1d(ids, d.ids)
            if len(common) < 4:
                continue
            m = np.isin(d.ids, common)
            T_cb, _ = solve_pnp(d.object_points[m], d.image_points[m], ce.K, ce.dist)
            own = apply(ce.T_world_cam @ T_cb, obj[common])
            tri = pts[np.searchsorted(ids, common)]
            dists.append(float(np.mean(np.linalg.norm(own - tri, axis=1)) * 1000))
        if dists:
            ce.loo_mm = float(np.mean(dists))
            ce.loo_max_mm = float(np.max(dists))


def compare_to_truth(res: ExtrinsicsResult, T_world_cam_true: Mapping[str, NDArray]) -> dict[str, tuple[float, float]]:
    """Per camera (translation error mm, rotation error deg) against ground truth."""
    return {c: (translation_distance(res.cameras[c].T_world_cam, T) * 1000,
                float(np.degrees(rotation_angle(res.cameras[c].T_world_cam, T))))
            for c, T in T_world_cam_true.items() if c in res.cameras}


def locate_board(dets: Mapping[str, Detection | None], cameras: Mapping[str, tuple[NDArray, NDArray, NDArray]],
                 min_corners: int = 6) -> tuple[NDArray[np.float64] | None, float]:
    """``T_world_board`` from every camera that sees the board at once (calibrated cameras:
    name -> (K, dist, T_world_cam)): PnP in the best view, then a joint reprojection fit.
    Returns (pose or None, RMS px)."""
    views = [(c, d) for c, d in dets.items() if d is not None and len(d) >= min_corners and c in cameras]
    if not views:
        return None, float("nan")
    c0, d0 = max(views, key=lambda cd: len(cd[1]))
    K0, D0, T_wc0 = cameras[c0]
    T_cb, _ = solve_pnp(d0.object_points, d0.image_points, K0, D0)
    x0 = T_to_vec(T_wc0 @ T_cb)
    T_cw = {c: invert(cameras[c][2]) for c, _ in views}

    def fun(x: NDArray) -> NDArray:
        T = vec_to_T(x)
        return np.concatenate([(project_points(apply(T_cw[c] @ T, d.object_points), cameras[c][0], cameras[c][1])
                                - d.image_points).ravel() for c, d in views])

    sol = least_squares(fun, x0, loss="soft_l1", f_scale=1.0, x_scale="jac")
    r = sol.fun.reshape(-1, 2)
    return vec_to_T(sol.x), float(np.sqrt(np.mean(np.sum(r ** 2, 1))))
