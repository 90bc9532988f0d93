"""Rigid 4x4 homogeneous transforms: build, validate, invert, compose, apply.

All transforms are ``numpy`` float64 arrays of shape (4, 4) named ``T_a_b``
(maps points in frame ``b`` to frame ``a``), translations in metres.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.core.errors import ConfigError

#: Default tolerance on ``R^T R - I`` (max abs entry) and on ``det(R) - 1``.
RIGID_TOL = 1e-6


def make_T(R: ArrayLike | None = None, t: ArrayLike | None = None) -> NDArray[np.float64]:
    """Build ``T`` from a 3x3 rotation ``R`` (default identity) and translation ``t`` (m)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = np.asarray(R, dtype=float).reshape(3, 3)
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def rotation_about_z(yaw: float) -> NDArray[np.float64]:
    """3x3 rotation by ``yaw`` radians about +z (turns +x towards +y)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rigid_problem(T: ArrayLike, tol: float = RIGID_TOL) -> str | None:
    """Return why ``T`` is not a rigid transform, or ``None`` if it is.

    Checks: shape (4, 4), finite, last row [0, 0, 0, 1], rotation orthonormal
    within ``tol`` and det = +1 within ``tol`` (a reflection is refused).
    """
    try:
        A = np.asarray(T, dtype=float)
    except (TypeError, ValueError):
        return "is not a numeric matrix"
    if A.shape != (4, 4):
        return f"has shape {A.shape}, expected (4, 4)"
    if not np.all(np.isfinite(A)):
        return "contains NaN or inf"
    if not np.allclose(A[3], [0.0, 0.0, 0.0, 1.0], atol=tol):
        return f"last row is {A[3].tolist()}, expected [0, 0, 0, 1]"
    R = A[:3, :3]
    ortho = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if ortho > tol:
        return f"rotation is not orthonormal (max |R^T R - I| = {ortho:.3g} > {tol:g})"
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > tol:
        return f"rotation has det = {det:+.6f}, expected +1 (a reflection)" if det < 0 else (
            f"rotation has det = {det:.6f}, expected +1"
        )
    return None


def rigid_reason(problem: str) -> str:
    """A :func:`rigid_problem` answer as a clause: "it has shape ...", "its rotation is ..."."""
    return f"its {problem}" if problem.startswith(("rotation", "last row")) else f"it {problem}"


def is_rigid(T: ArrayLike, tol: float = RIGID_TOL) -> bool:
    """True if ``T`` is a valid rigid transform (see :func:`rigid_problem`)."""
    return rigid_problem(T, tol) is None


def validate_rigid(T: ArrayLike, name: str = "transform", tol: float = RIGID_TOL) -> NDArray[np.float64]:
    """Return ``T`` as a float64 (4, 4) array, or raise :class:`ConfigError` naming ``name``."""
    problem = rigid_problem(T, tol)
    if problem is not None:
        raise ConfigError(f"{name} {problem}")
    return np.asarray(T, dtype=float).copy()


def invert(T: ArrayLike) -> NDArray[np.float64]:
    """Inverse of a rigid transform: ``T_b_a`` from ``T_a_b`` (exact, no matrix inverse)."""
    A = np.asarray(T, dtype=float)
    R = A[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ A[:3, 3]
    return out


def compose(*Ts: ArrayLike) -> NDArray[np.float64]:
    """Product ``T_0 @ T_1 @ ...``; ``compose(T_a_b, T_b_c) == T_a_c``."""
    out = np.eye(4)
    for T in Ts:
        out = out @ np.asarray(T, dtype=float)
    return out


def apply(T: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """Map points (shape (3,) or (N, 3), metres) from frame ``b`` into frame ``a`` by ``T_a_b``."""
    A = np.asarray(T, dtype=float)
    P = np.asarray(points, dtype=float)
    return P @ A[:3, :3].T + A[:3, 3]


def orthonormalize(R: ArrayLike) -> NDArray[np.float64]:
    """Nearest rotation matrix (SVD projection, det = +1) to a 3x3 matrix."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=float))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def translation_distance(T_a: ArrayLike, T_b: ArrayLike) -> float:
    """Distance in metres between the translations of two transforms."""
    return float(np.linalg.norm(np.asarray(T_a)[:3, 3] - np.asarray(T_b)[:3, 3]))


def rotation_angle(T_a: ArrayLike, T_b: ArrayLike) -> float:
    """Angle in radians of the relative rotation between two transforms (or 3x3 rotations)."""
    Ra = np.asarray(T_a, dtype=float)[:3, :3]
    Rb = np.asarray(T_b, dtype=float)[:3, :3]
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def as_matrix_list(T: ArrayLike) -> list[list[float]]:
    """A transform as nested Python lists (for YAML / JSON)."""
    return [[float(v) for v in row] for row in np.asarray(T, dtype=float)]


def stack_apply(Ts: Sequence[ArrayLike], points: ArrayLike) -> NDArray[np.float64]:
    """Apply a chain ``Ts[0] @ Ts[1] @ ...`` to points."""
    return apply(compose(*Ts), points)
