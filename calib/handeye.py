"""Robot base in world (eye-to-hand): a board held by the flange, seen by calibrated cameras.

Unknowns: ``X = T_world_base`` and ``Y = T_tool0_board``; per robot pose ``i`` the chain
``T_world_board_i = X @ T_base_tool0_i @ Y`` (``T_base_tool0_i`` from forward kinematics,
``T_world_board_i`` from the cameras). Closed form first with
``cv2.calibrateRobotWorldHandEye`` (SHAH by default), in its ``A_i X' = Z' B_i`` form:
``world2cam`` <- ``T_world_board_i``, ``base2gripper`` <- ``T_base_tool0_i`` (FK, not
inverted); it returns ``base2world`` = ``T_board_tool0`` and ``gripper2cam`` = ``T_world_base``.
Then a nonlinear refinement over both unknowns with ``least_squares``: reprojection of the
board corners into every camera that saw them (robust loss), or — without image
observations — the 3D corner distances between the chain and the measured board poses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from calib.boards import BoardSpec, Detection
from calib.geometry import T_to_vec, vec_to_T
from s2r.core.errors import S2RError
from transforms.rigid import apply, invert, rotation_angle, translation_distance

METHODS = {"SHAH": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "LI": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}


@dataclass
class HandEyeConfig:
    """method: closed-form solver (SHAH or LI); refine: nonlinear refinement; loss/f_scale:
    robust loss (f_scale in sigma units); min_poses; min_rotation_deg: the flange must turn at
    least this much about two different axes; image_sigma_px / board_sigma_mm: measurement
    noise of the corners (image) or of measured board corners (3D fallback); robot_sigma_mm /
    robot_sigma_deg: repeatability of the robot's FK pose (prior of the per-pose nuisance)."""

    method: str = "SHAH"
    refine: bool = True
    loss: str = "soft_l1"
    f_scale: float = 3.0
    min_poses: int = 6
    min_rotation_deg: float = 15.0
    image_sigma_px: float = 0.3
    board_sigma_mm: float = 1.0
    robot_sigma_mm: float = 0.5
    robot_sigma_deg: float = 0.02


@dataclass
class HandEyeResult:
    """``T_world_base`` and ``T_tool0_board`` with per-pose residuals (mm, deg, px)."""

    T_world_base: NDArray[np.float64]
    T_tool0_board: NDArray[np.float64]
    T_world_base_closed_form: NDArray[np.float64]
    per_pose_mm: list[float]
    per_pose_deg: list[float]
    per_pose_px: list[float]
    rms_mm: float
    rms_px: float
    n_poses: int
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "T_world_base": self.T_world_base.tolist(),
            "T_tool0_board": self.T_tool0_board.tolist(),
            "closed_form_change_mm": translation_distance(self.T_world_base, self.T_world_base_closed_form) * 1000,
            "closed_form_change_deg": float(np.degrees(rotation_angle(self.T_world_base, self.T_world_base_closed_form))),
            "rms_mm": self.rms_mm,
            "rms_px": self.rms_px,
            "poses": self.n_poses,
            "per_pose_mm": self.per_pose_mm,
            "per_pose_deg": self.per_pose_deg,
            "per_pose_px": self.per_pose_px,
            "warnings": self.warnings,
        }

    def summary(self) -> str:
        t = self.T_world_base[:3, 3]
        yaw = float(np.degrees(np.arctan2(self.T_world_base[1, 0], self.T_world_base[0, 0])))
        worst = int(np.argmax(self.per_pose_mm)) if self.per_pose_mm else -1
        lines = [
            f"robot base: T_world_base at ({t[0]:+.4f}, {t[1]:+.4f}, {t[2]:+.4f}) m, yaw {yaw:+.2f} deg "
            f"from {self.n_poses} poses",
            f"  residuals: corners {self.rms_mm:.2f} mm RMS (worst pose {worst}: "
            f"{self.per_pose_mm[worst] if worst >= 0 else float('nan'):.2f} mm), "
            f"board rotation {np.sqrt(np.mean(np.square(self.per_pose_deg))):.3f} deg RMS, "
            f"reprojection {self.rms_px:.3f} px",
        ]
        lines += [f"  WARNING: {w}" for w in self.warnings]
        return "\n".join(lines)


def check_rotation_diversity(T_base_tool0: Sequence[NDArray], min_deg: float) -> None:
    """Raise S2RError unless the flange turned >= ``min_deg`` about two non-parallel axes."""
    R0 = T_base_tool0[0][:3, :3]
    axes, angles = [], []
    for T in T_base_tool0:
        rv = cv2.Rodrigues(np.ascontiguousarray(R0.T @ T[:3, :3]))[0].reshape(3)
        a = float(np.linalg.norm(rv))
        angles.append(np.degrees(a))
        if np.degrees(a) > 2.0:
            axes.append(rv / a * np.degrees(a))
    spread = max(angles) if angles else 0.0
    second = float(np.linalg.svd(np.array(axes), compute_uv=False)[1] / np.sqrt(len(axes))) if len(axes) >= 2 else 0.0
    if spread < min_deg or second < min_deg / 3:
        raise S2RError(
            f"robot poses are degenerate for hand-eye: the flange orientation varies by {spread:.1f} deg "
            f"(about a second axis ~{second:.1f} deg); capture poses that tilt the flange by "
            f">= {min_deg:g} deg about at least two different axes (not only translations or one rotation axis)"
        )


def calibrate_robot_base(
    T_base_tool0: Sequence[NDArray],
    T_world_board: Sequence[NDArray | None],
    spec: BoardSpec | None = None,
    observations: Mapping[str, Sequence[Detection | None]] | None = None,
    cameras: Mapping[str, tuple[NDArray, NDArray, NDArray]] | None = None,
    config: HandEyeConfig | None = None,
) -> HandEyeResult:
    """Solve ``T_world_base`` and ``T_tool0_board``.

    Args:
        T_base_tool0: per pose, FK of the robot (metres).
        T_world_board: per pose, the board measured by the cameras (None where not seen).
        spec: the board (needed for residuals in mm and for image refinement).
        observations: per camera, per pose the board detection (enables the reprojection refinement).
        cameras: per camera (K, dist, T_world_cam).
    """
    cfg = config or HandEyeConfig()
    if len(T_base_tool0) != len(T_world_board):
        raise S2RError(f"{len(T_base_tool0)} robot poses but {len(T_world_board)} board poses: they must pair up")
    idx = [i for i, T in enumerate(T_world_board) if T is not None and np.all(np.isfinite(T))]
    if len(idx) < cfg.min_poses:
        raise S2RError(
            f"only {len(idx)} robot poses with the board seen by a camera (need >= {cfg.min_poses}, 15-30 advised); "
            "capture more poses with the board held by the flange in view of the cameras"
        )
    A = [np.asarray(T_world_board[i], float) for i in idx]
    B = [np.asarray(T_base_tool0[i], float) for i in idx]
    check_rotation_diversity(B, cfg.min_rotation_deg)
    if cfg.method.upper() not in METHODS:
        raise S2RError(f"hand-eye method '{cfg.method}' unknown; expected one of {', '.join(METHODS)}")
    try:
        R_bw, t_bw, R_gc, t_gc = cv2.calibrateRobotWorldHandEye(
            [a[:3, :3] for a in A], [a[:3, 3].reshape(3, 1) for a in A],
            [b[:3, :3] for b in B], [b[:3, 3].reshape(3, 1) for b in B], method=METHODS[cfg.method.upper()])
    except cv2.error as exc:
        raise S2RError(f"hand-eye solver failed ({str(exc).strip().splitlines()[-1]}); capture more varied poses") from None
    T_board_tool0 = np.eye(4)
    T_board_tool0[:3, :3], T_board_tool0[:3, 3] = R_bw, np.asarray(t_bw).reshape(3)
    X0 = np.eye(4)
    X0[:3, :3], X0[:3, 3] = R_gc, np.asarray(t_gc).reshape(3)
    Y0 = invert(T_board_tool0)
    obj = spec.object_points() if spec is not None else np.array(
        [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0.1, 0.1, 0]], float)

    use_img = cfg.refine and observations is not None and cameras is not None and spec is not None
    if use_img:
        rows = []
        for cam, dets in observations.items():
            K, dist, T_wc = cameras[cam]
            T_cw = invert(T_wc)
            for i in idx:
                d = dets[i] if i < len(dets) else None
                if d is not None and len(d) >= 4:
                    rows.append((i, cam, K, dist, T_cw, d))

    # Robot pose noise is modelled: T_world_board_i = X @ FK_i @ D_i @ Y with a small per-pose
    # nuisance D_i (rotation vector, translation) under a Gaussian prior (robot_sigma_*). Without it,
    # corner positions would over-weight the robot's translation noise and bias X's rotation.
    n = len(idx)
    pos = {i: k for k, i in enumerate(idx)}
    sig_r = np.radians(max(cfg.robot_sigma_deg, 1e-6))
    sig_t = max(cfg.robot_sigma_mm, 1e-6) / 1000.0
    FK = {i: np.asarray(T_base_tool0[i], float) for i in idx}

    FK_stack = np.stack([FK[i] for i in idx])

    def chains(x: NDArray) -> NDArray:
        """T_world_board predicted for every pose in ``idx`` order, (n, 4, 4)."""
        d = x[12:].reshape(n, 6)
        D = np.tile(np.eye(4), (n, 1, 1))
        D[:, :3, :3] = Rotation.from_rotvec(d[:, :3] * sig_r).as_matrix()
        D[:, :3, 3] = d[:, 3:] * sig_t
        return vec_to_T(x[:6]) @ FK_stack @ D @ vec_to_T(x[6:12])

    def chain(x: NDArray, i: int) -> NDArray:
        return chains(x)[pos[i]]

    if use_img:
        row_list = [r for r in rows]
    else:
        row_list = [(i, None, None, None, None, None) for i in idx]
    meas = {i: apply(np.asarray(T_world_board[i], float), obj) for i in idx}
    if use_img and row_list:
        cam_names = sorted({r[1] for r in row_list})
        ci = {c: k for k, c in enumerate(cam_names)}
        Tcw = {r[1]: r[4] for r in row_list}
        Ks = {r[1]: r[2] for r in row_list}
        Ds = {r[1]: np.asarray(r[3], float) for r in row_list}
        p_k = np.concatenate([np.full(len(r[5]), pos[r[0]]) for r in row_list])
        p_c = np.concatenate([np.full(len(r[5]), ci[r[1]]) for r in row_list])
        p_X = np.concatenate([r[5].object_points for r in row_list])
        p_uv = np.concatenate([r[5].image_points for r in row_list])
        R_cw = np.stack([Tcw[c][:3, :3] for c in cam_names])[p_c]
        t_cw = np.stack([Tcw[c][:3, 3] for c in cam_names])[p_c]
        f4 = np.stack([[Ks[c][0, 0], Ks[c][1, 1], Ks[c][0, 2], Ks[c][1, 2]] for c in cam_names])[p_c]
        dd = np.stack([Ds[c] for c in cam_names])[p_c]
    else:
        p_k = np.concatenate([np.full(len(obj), pos[i]) for i in idx])
        p_X = np.tile(obj, (n, 1))
        p_meas = np.concatenate([meas[i] for i in idx])

    def fun(x: NDArray) -> NDArray:
        C = chains(x)
        Xw = np.einsum("nij,nj->ni", C[p_k, :3, :3], p_X) + C[p_k, :3, 3]
        if use_img and row_list:
            Xc = np.einsum("nij,nj->ni", R_cw, Xw) + t_cw
            xn, yn = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
            r2 = xn * xn + yn * yn
            rad = 1 + r2 * (dd[:, 0] + r2 * (dd[:, 1] + r2 * dd[:, 4]))
            xd = xn * rad + 2 * dd[:, 2] * xn * yn + dd[:, 3] * (r2 + 2 * xn * xn)
            yd = yn * rad + dd[:, 2] * (r2 + 2 * yn * yn) + 2 * dd[:, 3] * xn * yn
            res = np.column_stack([f4[:, 0] * xd + f4[:, 2] - p_uv[:, 0], f4[:, 1] * yd + f4[:, 3] - p_uv[:, 1]])
            res = res.ravel() / cfg.image_sigma_px
        else:
            res = ((Xw - p_meas) * 1000).ravel() / cfg.board_sigma_mm
        return np.concatenate([res, x[12:]])  # + priors on the per-pose nuisances (sigma units)

    x0 = np.concatenate([T_to_vec(X0), T_to_vec(Y0), np.zeros(6 * n)])
    if cfg.refine:
        from scipy.sparse import lil_matrix

        per = 2 if (use_img and row_list) else 3
        M = len(p_k)
        S = lil_matrix((per * M + 6 * n, len(x0)), dtype=np.int8)
        rr = (np.arange(M)[:, None] * per + np.arange(per)[None, :]).ravel()
        kk = np.repeat(p_k, per)
        for col in range(12):
            S[rr, col] = 1
        for col in range(6):
            S[rr, 12 + 6 * kk + col] = 1
        r0 = per * M
        for k in range(6 * n):
            S[r0 + k, 12 + k] = 1
        sol = least_squares(fun, x0, jac_sparsity=S.tocsr(), loss=cfg.loss, f_scale=cfg.f_scale, x_scale="jac",
                            xtol=1e-10, ftol=1e-10, tr_options={"atol": 1e-10, "btol": 1e-10})
        x = sol.x
    else:
        x = x0
    X, Y = vec_to_T(x[:6]), vec_to_T(x[6:12])
    per_mm, per_deg, per_px = [], [], []
    for i in idx:
        Tc = chain(x, i)
        per_mm.append(float(np.sqrt(np.mean(np.sum((apply(Tc, obj) - apply(T_world_board[i], obj)) ** 2, 1))) * 1000))
        per_deg.append(float(np.degrees(rotation_angle(Tc, T_world_board[i]))))
    rms_px = float("nan")
    if use_img and rows:
        r2s = np.sum((fun(x)[: -6 * n].reshape(-1, 2) * cfg.image_sigma_px) ** 2, 1)
        rms_px = float(np.sqrt(np.mean(r2s)))
        for k in range(n):
            m = p_k == k
            per_px.append(float(np.sqrt(np.mean(r2s[m]))) if m.any() else float("nan"))
    warns = []
    med = float(np.median(per_mm))
    for k, i in enumerate(idx):
        if per_mm[k] > max(5 * med, 2.0):
            warns.append(f"pose {i}: residual {per_mm[k]:.2f} mm (median {med:.2f} mm): check FK/timing of this pose")
    return HandEyeResult(X, Y, X0, per_mm, per_deg, per_px, float(np.sqrt(np.mean(np.square(per_mm)))),
                         rms_px, len(idx), warns)
