"""Closed-form UR5e inverse kinematics (up to 8 solutions per tool0 pose), vectorised.

Derivation on the standard DH table of :mod:`s2r.robot.dh`. With the chain
``R_1_6 = Rz(q2 + q3 + q4) Ry(-q5) Rz(q6)`` (frame 1 after the shoulder twist):

- the wrist centre ``p5 = p_tool0 - d6 z_tool`` lies ``d4`` along the shoulder-lift
  axis ``z1 = (sin q1, -cos q1, 0)``: ``q1 = atan2(p5y, p5x) + asin(d4 / r)`` or
  ``+ pi - asin(d4 / r)`` (needs ``r >= d4``);
- ``cos q5 = z1 . z_tool``; ``q6`` and ``q2 + q3 + q4`` from ``R_1_6`` (ZYZ angles);
- ``q2``, ``q3`` from the planar two-link arm (``a2``, ``a3``) to frame 3.

Used to seed the numeric IK from a cold start; angles are in (-pi, pi].
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.robot.dh import UR5E_A, UR5E_D
from transforms.sim_mapping import wrap_angle

_D1, _, _, _D4, _D5, _D6 = UR5E_D
_A2, _A3 = UR5E_A[1], UR5E_A[2]


def ur_ik_analytic(
    T_base_tool0: ArrayLike, q6_singular: float = 0.0, eps: float = 1e-9
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """All closed-form solutions for tool0 poses ``T`` ((4, 4) or (B, 4, 4), base frame, m).

    Returns ``(Q, valid)``: ``Q`` (B, 8, 6) joint angles in rad and ``valid`` (B, 8).
    Solution index bits: 4 = second shoulder branch, 2 = negative wrist (q5 < 0),
    1 = second elbow branch. At a wrist singularity (sin q5 ~ 0) q6 is set to ``q6_singular``.
    """
    T = np.asarray(T_base_tool0, dtype=float)
    if T.ndim == 2:
        T = T[None]
    B = T.shape[0]
    R = T[:, :3, :3]
    p = T[:, :3, 3]
    z6 = R[:, :, 2]
    p5 = p - _D6 * z6
    r = np.hypot(p5[:, 0], p5[:, 1])
    ok1 = r >= _D4 - eps
    psi = np.arctan2(p5[:, 1], p5[:, 0])
    s = np.arcsin(np.clip(_D4 / np.maximum(r, 1e-12), -1.0, 1.0))
    q1 = np.stack([psi + s, psi + np.pi - s], axis=1)  # (B, 2)

    Q = np.zeros((B, 2, 2, 2, 6))
    valid = np.zeros((B, 2, 2, 2), dtype=bool)
    for i in range(2):
        t1 = q1[:, i]
        c1, s1 = np.cos(t1), np.sin(t1)
        # R_0_1 = Rz(q1) Rx(pi/2): columns x1 = (c1, s1, 0), y1 = (0, 0, 1), z1 = (s1, -c1, 0)
        R01 = np.zeros((B, 3, 3))
        R01[:, 0, 0], R01[:, 1, 0] = c1, s1
        R01[:, 2, 1] = 1.0
        R01[:, 0, 2], R01[:, 1, 2] = s1, -c1
        R16 = np.einsum("bji,bjk->bik", R01, R)
        c5 = np.clip(R16[:, 2, 2], -1.0, 1.0)
        for j in range(2):
            t5 = np.arccos(c5) * (1.0 if j == 0 else -1.0)
            s5 = np.sin(t5)
            sing = np.abs(s5) < 1e-10
            s5s = np.where(sing, 1.0, s5)
            t6 = np.where(sing, q6_singular, np.arctan2(-R16[:, 2, 1] / s5s, R16[:, 2, 0] / s5s))
            phi_reg = np.arctan2(-R16[:, 1, 2] / s5s, -R16[:, 0, 2] / s5s)
            # singular: R16 ~ Rz(phi -+ q6) -> phi from the xy block
            phi_sing = np.arctan2(R16[:, 1, 0], R16[:, 0, 0]) + np.where(c5 > 0, 1.0, -1.0) * (-t6)
            phi = np.where(sing, phi_sing, phi_reg)
            # frame-4 origin, then frame-3 origin, in frame 1 (origin of frame 1 at (0, 0, d1))
            p1 = np.einsum("bji,bj->bi", R01, p5 - np.array([0.0, 0.0, _D1]))
            z4_in1 = np.stack([np.sin(phi), -np.cos(phi), np.zeros(B)], axis=1)  # Rz(phi) (0, -1, 0)
            p14 = p1 - _D5 * z4_in1
            px, py = p14[:, 0], p14[:, 1]
            L2 = px * px + py * py
            c3 = (L2 - _A2 * _A2 - _A3 * _A3) / (2 * _A2 * _A3)
            ok3 = np.abs(c3) <= 1.0 + 1e-12
            for k in range(2):
                t3 = np.arccos(np.clip(c3, -1.0, 1.0)) * (1.0 if k == 0 else -1.0)
                t2 = np.arctan2(py, px) - np.arctan2(_A3 * np.sin(t3), _A2 + _A3 * np.cos(t3))
                t4 = phi - t2 - t3
                Q[:, i, j, k] = np.stack([t1, t2, t3, t4, t5, t6], axis=1)
                valid[:, i, j, k] = ok1 & ok3
    Q = wrap_angle(Q)
    return Q.reshape(B, 8, 6), valid.reshape(B, 8)


def ur_ik_analytic_one(
    T_base_tool0: ArrayLike, q6_singular: float = 0.0
) -> tuple[list[tuple[float, ...]], float]:
    """Closed-form IK of one tool0 pose (scalar ``math``, ~20 us): the same solutions as
    :func:`ur_ik_analytic`, only the valid ones, each a 6-tuple in (-pi, pi].

    Returns ``(solutions, reach_excess_m)``; ``reach_excess_m`` > 0 says how far (m) the
    wrist is out of reach when there is no solution: beyond ``|a2| + |a3|`` from the
    shoulder, closer than ``||a2| - |a3||``, or closer than ``d4`` to the base z axis.
    """
    T = np.asarray(T_base_tool0, dtype=float).reshape(4, 4)
    (r00, r01, r02, px_), (r10, r11, r12, py_), (r20, r21, r22, pz_) = T[:3].tolist()
    p5x, p5y, p5z = px_ - _D6 * r02, py_ - _D6 * r12, pz_ - _D6 * r22
    r = math.hypot(p5x, p5y)
    if r < _D4:
        return [], _D4 - r
    psi = math.atan2(p5y, p5x)
    s = math.asin(_D4 / r)
    out: list[tuple[float, ...]] = []
    excess = math.inf
    lmax, lmin = abs(_A2) + abs(_A3), abs(abs(_A2) - abs(_A3))
    for t1 in (psi + s, psi + math.pi - s):
        c1, s1 = math.cos(t1), math.sin(t1)
        # R16 = R01^T R with R01 columns x1 = (c1, s1, 0), y1 = (0, 0, 1), z1 = (s1, -c1, 0)
        a00, a01, a02 = c1 * r00 + s1 * r10, c1 * r01 + s1 * r11, c1 * r02 + s1 * r12
        a10, a11, a12 = r20, r21, r22
        a20, a21, a22 = s1 * r00 - c1 * r10, s1 * r01 - c1 * r11, s1 * r02 - c1 * r12
        c5 = max(-1.0, min(1.0, a22))
        p1x, p1y = c1 * p5x + s1 * p5y, p5z - _D1
        for sgn5 in (1.0, -1.0):
            t5 = sgn5 * math.acos(c5)
            s5 = math.sin(t5)
            if abs(s5) < 1e-10:
                t6 = q6_singular
                phi = math.atan2(a10, a00) - (t6 if c5 > 0 else -t6)
            else:
                t6 = math.atan2(-a21 / s5, a20 / s5)
                phi = math.atan2(-a12 / s5, -a02 / s5)
            qx = p1x - _D5 * math.sin(phi)
            qy = p1y + _D5 * math.cos(phi)
            L2 = qx * qx + qy * qy
            L = math.sqrt(L2)
            c3 = (L2 - _A2 * _A2 - _A3 * _A3) / (2 * _A2 * _A3)
            if abs(c3) > 1.0 + 1e-12:
                excess = min(excess, max(L - lmax, lmin - L))
                continue
            base3 = math.acos(max(-1.0, min(1.0, c3)))
            for t3 in (base3, -base3):
                t2 = math.atan2(qy, qx) - math.atan2(_A3 * math.sin(t3), _A2 + _A3 * math.cos(t3))
                t4 = phi - t2 - t3
                out.append(tuple(wrap_angle(v) for v in (t1, t2, t3, t4, t5, t6)))
    return out, (0.0 if out else float(excess))
