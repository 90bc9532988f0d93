"""Camera intrinsics from board views (Zhang's method via ``cv2.calibrateCameraExtended``).

Robust loop: calibrate, drop views whose per-view RMS exceeds ``reject_k`` x the median
(and ``reject_min_px``), recalibrate, until nothing more is dropped. Checks: enough views,
enough tilt between views (all board planes nearly parallel is degenerate), image coverage
of the corners (a coarse grid; too little coverage warns: distortion is then extrapolated).

Also: RealSense factory intrinsics (pyrealsense2 ``rs.intrinsics`` fields as JSON).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from calib.boards import Detection
from s2r.core.errors import ConfigError, S2RError
from s2r.core.json_file import load_json

#: Distortion models: which of (k1, k2, p1, p2, k3) are estimated.
DIST_MODELS = ("none", "k1", "k1k2", "k1k2p1p2", "full")


@dataclass
class IntrinsicsConfig:
    """Options of :func:`calibrate_intrinsics`.

    dist_model: one of ``DIST_MODELS`` (``k1k2p1p2`` fixes k3 = 0).
    fix_aspect: estimate one focal length (fx = fy).
    fix_principal_point: keep (cx, cy) at the image centre / the initial guess.
    reject_k, reject_min_px: a view is dropped when its RMS > max(reject_k * median, reject_min_px).
    min_views, min_corners: a view needs ``min_corners`` corners; the calibration ``min_views`` views.
    min_tilt_deg: the board normals must spread at least this much (degrees) across the views.
    coverage_grid, min_coverage: (cols, rows) cells over the image; warn below ``min_coverage``.
    """

    dist_model: str = "k1k2p1p2"
    fix_aspect: bool = False
    fix_principal_point: bool = False
    reject_k: float = 3.0
    reject_min_px: float = 0.5
    max_reject_rounds: int = 5
    min_views: int = 4
    min_corners: int = 8
    min_tilt_deg: float = 10.0
    coverage_grid: tuple[int, int] = (8, 6)
    min_coverage: float = 0.5
    K_guess: NDArray[np.float64] | None = None


@dataclass
class ViewResult:
    """One view: its file, corners, per-view RMS (px), whether it was used, why not."""

    source: str
    n_corners: int
    rms_px: float
    used: bool
    reason: str = ""
    rvec: NDArray[np.float64] | None = None
    tvec: NDArray[np.float64] | None = None


@dataclass
class IntrinsicsResult:
    """Calibrated intrinsics (pixels, OpenCV convention) and the evidence for them."""

    width: int
    height: int
    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    rms_px: float
    views: list[ViewResult]
    coverage: float
    tilt_spread_deg: float
    std: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    source: str = "calibration"

    @property
    def views_used(self) -> int:
        return sum(v.used for v in self.views)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (keys fx, fy, cx, cy, dist, rms_px, views_used, ...)."""
        return {
            "width": int(self.width),
            "height": int(self.height),
            "fx": float(self.K[0, 0]),
            "fy": float(self.K[1, 1]),
            "cx": float(self.K[0, 2]),
            "cy": float(self.K[1, 2]),
            "K": self.K.tolist(),
            "dist": [float(v) for v in self.dist],
            "rms_px": float(self.rms_px),
            "views_used": int(self.views_used),
            "views_total": len(self.views),
            "views_rejected": [
                {"source": v.source, "rms_px": v.rms_px, "reason": v.reason} for v in self.views if not v.used
            ],
            "per_view_rms_px": {v.source: v.rms_px for v in self.views},
            "coverage": float(self.coverage),
            "tilt_spread_deg": float(self.tilt_spread_deg),
            "std": dict(self.std),
            "warnings": list(self.warnings),
            "source": self.source,
        }

    def summary(self) -> str:
        """Human-readable summary (several lines)."""
        lines = [
            f"intrinsics ({self.source}): {self.width}x{self.height}",
            f"  fx {self.K[0, 0]:.2f}  fy {self.K[1, 1]:.2f}  cx {self.K[0, 2]:.2f}  cy {self.K[1, 2]:.2f} px"
            + (f"  (1-sigma fx {self.std.get('fx', float('nan')):.2f} px)" if self.std else ""),
            "  dist k1 k2 p1 p2 k3: " + " ".join(f"{v:+.5f}" for v in self.dist),
            f"  RMS {self.rms_px:.3f} px over {self.views_used}/{len(self.views)} views; "
            f"corner coverage {self.coverage * 100:.0f}% of the image; board tilt spread {self.tilt_spread_deg:.1f} deg",
        ]
        for v in self.views:
            if not v.used:
                lines.append(f"  rejected {v.source}: {v.reason}")
        for w in self.warnings:
            lines.append(f"  WARNING: {w}")
        return "\n".join(lines)


def _flags(cfg: IntrinsicsConfig) -> int:
    if cfg.dist_model not in DIST_MODELS:
        raise ConfigError(f"distortion model '{cfg.dist_model}' unknown; expected one of {', '.join(DIST_MODELS)}")
    f = 0
    m = cfg.dist_model
    if m == "none":
        f |= cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    elif m == "k1":
        f |= cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    elif m == "k1k2":
        f |= cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    elif m == "k1k2p1p2":
        f |= cv2.CALIB_FIX_K3
    if cfg.fix_aspect:
        f |= cv2.CALIB_FIX_ASPECT_RATIO
    if cfg.fix_principal_point:
        f |= cv2.CALIB_FIX_PRINCIPAL_POINT
    return f


def coverage_fraction(points: Sequence[NDArray], size: tuple[int, int], grid: tuple[int, int]) -> tuple[float, NDArray]:
    """Fraction of ``grid`` (cols, rows) image cells holding at least one corner, and the
    (rows, cols) boolean occupancy."""
    w, h = size
    occ = np.zeros((grid[1], grid[0]), bool)
    for p in points:
        p = np.asarray(p).reshape(-1, 2)
        cx = np.clip((p[:, 0] / w * grid[0]).astype(int), 0, grid[0] - 1)
        cy = np.clip((p[:, 1] / h * grid[1]).astype(int), 0, grid[1] - 1)
        occ[cy, cx] = True
    return float(occ.mean()), occ


def _empty_regions(occ: NDArray) -> str:
    rows, cols = occ.shape
    names = []
    for (r0, r1, rn) in ((0, rows // 2, "top"), (rows - rows // 2, rows, "bottom")):
        for (c0, c1, cn) in ((0, cols // 2, "left"), (cols - cols // 2, cols, "right")):
            if occ[r0:r1, c0:c1].mean() < 0.34:
                names.append(f"{rn}-{cn}")
    return ", ".join(names)


def tilt_spread_deg(rvecs: Sequence[NDArray]) -> float:
    """Largest angle (degrees) between the board normals of any two views (camera frame)."""
    normals = [cv2.Rodrigues(np.asarray(r, float).reshape(3))[0][:, 2] for r in rvecs]
    best = 0.0
    for i in range(len(normals)):
        for j in range(i + 1, len(normals)):
            c = float(np.clip(normals[i] @ normals[j], -1, 1))
            best = max(best, math.degrees(math.acos(c)))
    return best


def calibrate_intrinsics(
    detections: Sequence[Detection], image_size: tuple[int, int] | None = None,
    config: IntrinsicsConfig | None = None, camera: str = "camera",
) -> IntrinsicsResult:
    """Intrinsics from board detections of one camera; ``image_size`` = (width, height).

    Raises :class:`S2RError` naming ``camera`` when there are too few usable views, when
    all views are nearly parallel (degenerate), or when the solver fails.
    """
    cfg = config or IntrinsicsConfig()
    dets = list(detections)
    if image_size is None:
        if not dets:
            raise S2RError(f"{camera}: no board views given")
        image_size = dets[0].image_size
    w, h = int(image_size[0]), int(image_size[1])
    for d in dets:
        if tuple(d.image_size) != (w, h):
            raise S2RError(f"{camera}: image {d.source} is {d.image_size[0]}x{d.image_size[1]}, "
                           f"expected {w}x{h} like the other views (one camera, one resolution)")
    views = [ViewResult(d.source, len(d), float("nan"), len(d) >= cfg.min_corners,
                        "" if len(d) >= cfg.min_corners else f"only {len(d)} corners (< {cfg.min_corners})")
             for d in dets]
    hint = ("capture more views: the whole board visible, tilted 20-45 deg about different axes, "
            "placed so the corners reach every part of the image")
    n_ok = sum(v.used for v in views)
    if n_ok < cfg.min_views:
        raise S2RError(f"{camera}: {n_ok} usable board views (need at least {cfg.min_views}); {hint}")
    flags = _flags(cfg)
    K0 = cfg.K_guess
    if K0 is None:
        f0 = 0.9 * max(w, h)
        K0 = np.array([[f0, 0, (w - 1) / 2], [0, f0, (h - 1) / 2], [0, 0, 1.0]])
    flags |= cv2.CALIB_USE_INTRINSIC_GUESS

    rounds = 0
    while True:
        idx = [i for i, v in enumerate(views) if v.used]
        if len(idx) < cfg.min_views:
            raise S2RError(f"{camera}: only {len(idx)} views left after rejecting bad ones "
                           f"(need {cfg.min_views}); {hint}")
        obj = [dets[i].object_points.astype(np.float32).reshape(-1, 1, 3) for i in idx]
        img = [dets[i].image_points.astype(np.float32).reshape(-1, 1, 2) for i in idx]
        try:
            rms, K, dist, rvecs, tvecs, std_in, _std_ex, per_view = cv2.calibrateCameraExtended(
                obj, img, (w, h), K0.copy(), np.zeros(5), flags=flags,
                criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12),
            )
        except cv2.error as exc:
            raise S2RError(f"{camera}: the intrinsic calibration failed ({str(exc).strip().splitlines()[-1]}); {hint}") from None
        per_view = np.asarray(per_view).reshape(-1)
        for k, i in enumerate(idx):
            views[i].rms_px = float(per_view[k])
            views[i].rvec = np.asarray(rvecs[k]).reshape(3)
            views[i].tvec = np.asarray(tvecs[k]).reshape(3)
        med = float(np.median(per_view))
        thr = max(cfg.reject_k * med, cfg.reject_min_px)
        bad = [i for k, i in enumerate(idx) if per_view[k] > thr]
        if not bad or rounds >= cfg.max_reject_rounds or len(idx) - len(bad) < cfg.min_views:
            break
        # drop the worst first, then recalibrate (a bad view biases the others' RMS)
        worst = max(bad, key=lambda i: views[i].rms_px)
        views[worst].used = False
        views[worst].reason = f"per-view RMS {views[worst].rms_px:.2f} px > {cfg.reject_k:g} x median {med:.2f} px"
        rounds += 1

    used = [v for v in views if v.used]
    spread = tilt_spread_deg([v.rvec for v in used])
    if spread < cfg.min_tilt_deg:
        raise S2RError(
            f"{camera}: the board planes of all {len(used)} views are within {spread:.1f} deg of each other "
            f"(degenerate: focal length and distance cannot be separated); capture views tilted by "
            f"20-45 deg about different axes (need a spread of at least {cfg.min_tilt_deg:g} deg)"
        )
    cov, occ = coverage_fraction([dets[i].image_points for i, v in enumerate(views) if v.used], (w, h), cfg.coverage_grid)
    warns = []
    if cov < cfg.min_coverage:
        where = _empty_regions(occ)
        warns.append(
            f"corners cover only {cov * 100:.0f}% of the image ({cfg.coverage_grid[0]}x{cfg.coverage_grid[1]} grid)"
            + (f"; no corners in the {where} part" if where else "")
            + ": distortion there is extrapolated; add views with the board near the image edges and corners"
        )
    std_in = np.asarray(std_in).reshape(-1)
    std = {k: float(std_in[i]) for i, k in enumerate(("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"))
           if i < std_in.size}
    return IntrinsicsResult(w, h, np.asarray(K, float), np.asarray(dist, float).reshape(-1)[:5], float(rms),
                            views, cov, spread, std, warns, source=f"{camera}: board calibration")


# ---------------------------------------------------------------------------------------
# RealSense factory intrinsics
_RS_FIELDS = ("width", "height", "ppx", "ppy", "fx", "fy")


def intrinsics_from_realsense(d: dict[str, Any], source: str = "<realsense>") -> IntrinsicsResult:
    """Intrinsics from a pyrealsense2 ``rs.intrinsics`` dump (fields width, height, ppx,
    ppy, fx, fy, model, coeffs[5] = k1 k2 p1 p2 k3). ``d`` may also hold such a record
    under a stream key (``color`` preferred)."""
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: expected a JSON object with fields {', '.join(_RS_FIELDS)}")
    if not all(k in d for k in _RS_FIELDS):
        for key in ("color", "colour", "rgb", "infrared", "depth"):
            if isinstance(d.get(key), dict):
                return intrinsics_from_realsense(d[key], f"{source}: {key}")
        missing = [k for k in _RS_FIELDS if k not in d]
        raise ConfigError(f"{source}: missing field(s) {', '.join(missing)} (pyrealsense2 intrinsics: "
                          "width, height, ppx, ppy, fx, fy, model, coeffs)")
    try:
        w, h = int(d["width"]), int(d["height"])
        fx, fy, cx, cy = (float(d[k]) for k in ("fx", "fy", "ppx", "ppy"))
        coeffs = np.asarray(d.get("coeffs", [0, 0, 0, 0, 0]), dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"{source}: width/height must be integers, fx/fy/ppx/ppy numbers, coeffs 5 numbers") from None
    if coeffs.size != 5:
        raise ConfigError(f"{source}: coeffs must have 5 values (k1 k2 p1 p2 k3), got {coeffs.size}")
    if not np.all(np.isfinite(coeffs)):
        raise ConfigError(f"{source}: coeffs contain NaN or inf")
    if not (fx > 0 and fy > 0 and 0 < cx < w and 0 < cy < h):
        raise ConfigError(f"{source}: implausible intrinsics fx={fx} fy={fy} ppx={cx} ppy={cy} for {w}x{h}")
    model = str(d.get("model", "brown_conrady")).lower().replace("distortion.", "")
    warns = []
    if model in ("inverse_brown_conrady",) and np.any(coeffs != 0):
        warns.append(f"model {model} is the inverse of OpenCV's distortion; coefficients used as-is are approximate")
    elif model not in ("none", "brown_conrady", "modified_brown_conrady", "inverse_brown_conrady"):
        raise ConfigError(f"{source}: distortion model '{model}' cannot be expressed as OpenCV k1 k2 p1 p2 k3")
    if model == "none":
        coeffs = np.zeros(5)
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    return IntrinsicsResult(w, h, K, coeffs, float("nan"), [], float("nan"), float("nan"), {}, warns,
                            source=f"RealSense factory ({source}, model {model})")


def load_realsense_json(path: str | os.PathLike) -> IntrinsicsResult:
    """Read :func:`intrinsics_from_realsense` input from a JSON file."""
    p = Path(path)
    return intrinsics_from_realsense(load_json(p, "RealSense intrinsics file"), str(p))
