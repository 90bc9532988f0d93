"""Safety envelope for robot commands: workspace box, tip height, base keep-out, speeds, steps.

Every command passes through :class:`SafetyEnvelope` before it reaches a robot. Each
check either **refuses** (raises :class:`s2r.core.errors.SafetyError` naming the limit, the
value and the limit) or **clamps** (returns the nearest allowed value and a message),
per ``SafetyConfig.mode``. Every checked command is logged to the ``s2r.robot.safety``
Python logger and to the in-memory :attr:`SafetyEnvelope.log`.

Frames: targets are pusher-tip points in ``world`` (m) or ``base`` (m, controller base
frame, mapped with ``T_world_base``); joint commands in rad.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.defaults import TCP_OFFSET_M
from s2r.core.errors import SafetyError
from s2r.robot.dh import Q_LOWER, Q_UPPER, QD_MAX
from transforms.rig import Rig, WorkspaceBox
from transforms.rigid import apply, invert

logger = logging.getLogger("s2r.robot.safety")


@dataclass
class SafetyConfig:
    """Limits (metres, seconds, radians). ``mode``: 'refuse' raises, 'clamp' corrects."""

    #: Allowed pusher-tip box in ``world`` (x, y, z).
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    #: Pusher-tip height range in ``world`` (m), on top of the box.
    tip_z_min_m: float = 0.005
    tip_z_max_m: float = 0.15
    #: Minimum horizontal distance of the tip from the base z axis (m).
    min_base_radius_m: float = 0.18
    #: Maximum pusher-tip speed between consecutive targets (m/s) and step (m).
    max_tip_speed_mps: float = 0.30
    max_tip_step_m: float = 0.05
    #: Maximum joint speed (rad/s; the UR5e allows pi) and step per command (rad).
    max_joint_speed: float = 1.5
    max_joint_step_rad: float = 0.25
    #: Joint position limits (rad).
    q_lower: tuple[float, ...] = tuple(Q_LOWER.tolist())
    q_upper: tuple[float, ...] = tuple(Q_UPPER.tolist())
    mode: Literal["refuse", "clamp"] = "refuse"
    #: Pusher tip offset (m) for ``check_joints(..., check_tip=True)``.
    tcp_offset_m: float = TCP_OFFSET_M
    #: Keep at most this many entries in the in-memory log (oldest dropped).
    max_log: int = 100_000

    def __post_init__(self) -> None:
        if self.mode not in ("refuse", "clamp"):
            raise SafetyError(f"SafetyConfig.mode must be 'refuse' or 'clamp', got {self.mode!r}")
        # every limit finite and positive: a NaN limit would turn its check off (x > nan is never true)
        for name in ("tip_z_min_m", "tip_z_max_m", "min_base_radius_m", "max_tip_speed_mps", "max_tip_step_m",
                     "max_joint_speed", "max_joint_step_rad", "tcp_offset_m"):
            v = getattr(self, name)
            try:
                ok = math.isfinite(float(v)) and float(v) > 0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise SafetyError(f"SafetyConfig.{name} must be a finite positive number, got {v!r}")
            setattr(self, name, float(v))
        if self.tip_z_max_m <= self.tip_z_min_m:
            raise SafetyError(
                f"SafetyConfig.tip_z_max_m = {self.tip_z_max_m} must exceed tip_z_min_m = {self.tip_z_min_m}")
        lo, hi = self._vector("workspace.min", self.workspace.min, 3), self._vector("workspace.max", self.workspace.max, 3)
        if np.any(hi <= lo):
            raise SafetyError(f"SafetyConfig.workspace: max {hi.tolist()} must exceed min {lo.tolist()} on every axis")
        if max(lo[2], self.tip_z_min_m) >= min(hi[2], self.tip_z_max_m):
            raise SafetyError(
                f"SafetyConfig: the tip height range [{self.tip_z_min_m}, {self.tip_z_max_m}] m does not overlap "
                f"the workspace z range [{lo[2]}, {hi[2]}] m")
        ql, qu = self._vector("q_lower", self.q_lower, 6), self._vector("q_upper", self.q_upper, 6)
        if np.any(qu <= ql):
            raise SafetyError("SafetyConfig.q_upper must exceed q_lower for every joint")
        if not (isinstance(self.max_log, int) and self.max_log > 0):
            raise SafetyError(f"SafetyConfig.max_log must be a positive integer, got {self.max_log!r}")
        if self.max_joint_speed > QD_MAX + 1e-12:
            raise SafetyError(
                f"SafetyConfig.max_joint_speed = {self.max_joint_speed:.3f} rad/s exceeds the UR5e limit {QD_MAX:.3f} rad/s"
            )


    @staticmethod
    def _vector(name: str, value: Any, n: int) -> NDArray[np.float64]:
        try:
            v = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise SafetyError(f"SafetyConfig.{name} must be {n} finite numbers, got {value!r}") from None
        if v.shape != (n,) or not np.all(np.isfinite(v)):
            raise SafetyError(f"SafetyConfig.{name} must be {n} finite numbers, got {v.tolist()}")
        return v


@dataclass
class LogEntry:
    """One checked command."""

    stamp: float
    kind: str  # "target" or "joints"
    requested: list[float]
    result: list[float] | None
    status: str  # "ok", "clamped", "refused"
    messages: list[str]


@dataclass
class CheckResult:
    """Outcome of a check: the (possibly clamped) value and what was changed."""

    value: NDArray[np.float64]
    clamped: bool
    messages: list[str]


class SafetyEnvelope:
    """Checks pusher targets and joint commands against :class:`SafetyConfig`.

    Remembers the last accepted target and joint command, for the speed and step limits;
    call :meth:`reset` (e.g. after a stop or a moveJ) to forget them.
    """

    def __init__(self, config: SafetyConfig | None = None, T_world_base: ArrayLike | None = None) -> None:
        self.config = config or SafetyConfig()
        self.T_world_base = np.eye(4) if T_world_base is None else np.asarray(T_world_base, dtype=float).copy()
        self.log: list[LogEntry] = []
        self._last_target: NDArray[np.float64] | None = None
        self._last_target_t: float | None = None
        self._last_q: NDArray[np.float64] | None = None
        self._last_q_t: float | None = None

    @classmethod
    def from_rig(cls, rig: Rig, **overrides: Any) -> "SafetyEnvelope":
        """Envelope with the rig's workspace box and ``T_world_base`` (``overrides`` go to SafetyConfig)."""
        if rig.T_world_base is None:
            raise SafetyError(f"{rig.source}: the rig has no robot.T_world_base; cannot place the safety envelope")
        cfg = SafetyConfig(workspace=rig.workspace, **overrides)
        return cls(cfg, rig.T_world_base)

    def reset(self) -> None:
        """Forget the last accepted command (no step/speed check on the next one)."""
        self._last_target = self._last_target_t = self._last_q = self._last_q_t = None

    # ------------------------------------------------------------------------------
    def _record(self, kind: str, req: NDArray, res: NDArray | None, status: str, msgs: list[str]) -> None:
        entry = LogEntry(time.time(), kind, req.tolist(), None if res is None else res.tolist(), status, msgs)
        self.log.append(entry)
        if len(self.log) > self.config.max_log:
            del self.log[: len(self.log) - self.config.max_log]
        level = logging.DEBUG if status == "ok" else logging.WARNING
        if logger.isEnabledFor(level):
            logger.log(level, "%s %s %s -> %s %s", kind, status, entry.requested, entry.result, "; ".join(msgs))

    def _violation(self, kind: str, req: NDArray, msgs: list[str]) -> None:
        """Refuse-mode: log and raise with every violated limit."""
        self._record(kind, req, None, "refused", msgs)
        raise SafetyError(f"{kind} command refused: " + "; ".join(msgs))

    def world_to_base(self, p_world: ArrayLike) -> NDArray[np.float64]:
        """A point (3,) in ``world`` (m) -> ``base`` (m)."""
        return apply(invert(self.T_world_base), np.asarray(p_world, dtype=float).reshape(3))

    def base_to_world(self, p_base: ArrayLike) -> NDArray[np.float64]:
        """A point (3,) in ``base`` (m) -> ``world`` (m)."""
        return apply(self.T_world_base, np.asarray(p_base, dtype=float).reshape(3))

    def tip_bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The allowed pusher-tip box in ``world`` (m): the workspace box with its z range
        narrowed to the tip height range; ``(lo, hi)``, each (3,)."""
        c = self.config
        lo = np.array([c.workspace.min[0], c.workspace.min[1], max(c.workspace.min[2], c.tip_z_min_m)])
        hi = np.array([c.workspace.max[0], c.workspace.max[1], min(c.workspace.max[2], c.tip_z_max_m)])
        return lo, hi

    # ------------------------------------------------------------------------------
    def check_target_world(self, p_world: ArrayLike, t: float | None = None) -> CheckResult:
        """Check a pusher-tip target in ``world`` (m) commanded at time ``t`` (s; None = no
        speed check). Returns the (clamped) target in world; raises SafetyError when refused."""
        c = self.config
        req = np.asarray(p_world, dtype=float).reshape(-1)
        if req.shape != (3,) or not np.all(np.isfinite(req)):
            self._violation("target", np.atleast_1d(req), [f"target must be 3 finite coordinates, got {req.tolist()}"])
        p = req.copy()
        msgs: list[str] = []
        lo, hi = self.tip_bounds()
        for i, ax in enumerate("xyz"):
            if p[i] < lo[i] or p[i] > hi[i]:
                bound = lo[i] if p[i] < lo[i] else hi[i]
                what = "tip height" if i == 2 else f"workspace {ax}"
                msgs.append(f"{what} {ax} = {p[i]:.4f} m outside [{lo[i]:.4f}, {hi[i]:.4f}] m (world)")
                p[i] = bound
        # keep-out cylinder around the base z axis
        pb = self.world_to_base(p)
        r = math.hypot(pb[0], pb[1])
        if r < c.min_base_radius_m:
            msgs.append(f"horizontal distance from the base axis {r:.4f} m < minimum {c.min_base_radius_m:.4f} m")
            d = pb[:2] / r if r > 1e-9 else np.array([1.0, 0.0])
            pb[:2] = d * c.min_base_radius_m
            p = self.base_to_world(pb)
            if np.any(p[:2] < lo[:2] - 1e-9) or np.any(p[:2] > hi[:2] + 1e-9):
                msgs.append("no point satisfies both the workspace box and the base keep-out here")
                self._violation("target", req, msgs)
        # step and speed against the last accepted target
        if self._last_target is not None:
            step = p - self._last_target
            dist = float(np.linalg.norm(step))
            allowed = c.max_tip_step_m
            if t is not None and self._last_target_t is not None:
                dt = t - self._last_target_t
                if dt > 0:
                    speed = dist / dt
                    if speed > c.max_tip_speed_mps:
                        msgs.append(f"pusher speed {speed:.3f} m/s > maximum {c.max_tip_speed_mps:.3f} m/s")
                    allowed = min(allowed, c.max_tip_speed_mps * dt)
            if dist > c.max_tip_step_m:
                msgs.append(f"pusher step {dist:.4f} m > maximum {c.max_tip_step_m:.4f} m")
            if dist > allowed:
                p = self._last_target + step * (allowed / dist)
                # the keep-out cylinder is not convex: the shortened step may end inside it
                pb = self.world_to_base(p)
                r = math.hypot(pb[0], pb[1])
                if r < c.min_base_radius_m:
                    d = pb[:2] / r if r > 1e-9 else np.array([1.0, 0.0])
                    pb[:2] = d * c.min_base_radius_m
                    q = self.base_to_world(pb)
                    ok = (float(np.linalg.norm(q - self._last_target)) <= allowed + 1e-12
                          and np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12))
                    p = q if ok else self._last_target.copy()
                    if not ok:
                        msgs.append("the shortened step would enter the base keep-out: holding the last target")
        if msgs and c.mode == "refuse":
            self._violation("target", req, msgs)
        self._last_target, self._last_target_t = p.copy(), t
        self._record("target", req, p, "clamped" if msgs else "ok", msgs)
        return CheckResult(p, bool(msgs), msgs)

    def check_target_base(self, p_base: ArrayLike, t: float | None = None) -> CheckResult:
        """:meth:`check_target_world` for a target in ``base`` (m); returns the result in base."""
        res = self.check_target_world(self.base_to_world(p_base), t)
        return CheckResult(self.world_to_base(res.value), res.clamped, res.messages)

    def check_joints(
        self, q: ArrayLike, t: float | None = None, q_current: ArrayLike | None = None, *, check_tip: bool = False
    ) -> CheckResult:
        """Check a joint command ``q`` (6, rad) at time ``t`` (s) against the limits and, versus
        ``q_current`` (or the last accepted command), the joint step and speed limits.
        ``check_tip``: also require the pusher tip (forward kinematics) inside the
        workspace box, height range and base keep-out; a violation there is always
        refused (a joint command cannot be clamped into a Cartesian box)."""
        c = self.config
        req = np.asarray(q, dtype=float).reshape(-1)
        if req.shape != (6,) or not np.all(np.isfinite(req)):
            self._violation("joints", np.atleast_1d(req), [f"joint command must be 6 finite angles, got {req.tolist()}"])
        out = req.copy()
        msgs: list[str] = []
        lo, hi = np.asarray(c.q_lower), np.asarray(c.q_upper)
        for j in range(6):
            if out[j] < lo[j] or out[j] > hi[j]:
                msgs.append(f"joint {j + 1} = {out[j]:.4f} rad outside its limits [{lo[j]:.4f}, {hi[j]:.4f}] rad")
        out = np.clip(out, lo, hi)
        ref = np.asarray(q_current, dtype=float).reshape(6) if q_current is not None else self._last_q
        if ref is not None:
            step = out - ref
            m = float(np.max(np.abs(step)))
            j = int(np.argmax(np.abs(step)))
            allowed = c.max_joint_step_rad
            if m > c.max_joint_step_rad:
                msgs.append(f"joint {j + 1} step {m:.4f} rad > maximum {c.max_joint_step_rad:.4f} rad")
            if t is not None and self._last_q_t is not None and t > self._last_q_t:
                dt = t - self._last_q_t
                if m / dt > c.max_joint_speed:
                    msgs.append(f"joint {j + 1} speed {m / dt:.3f} rad/s > maximum {c.max_joint_speed:.3f} rad/s")
                allowed = min(allowed, c.max_joint_speed * dt)
            if m > allowed:
                out = ref + step * (allowed / m)  # same direction, uniformly slowed
        if check_tip:
            tip_msgs = self._tip_problems(out)
            if tip_msgs:
                self._violation("joints", req, msgs + tip_msgs)
        if msgs and c.mode == "refuse":
            self._violation("joints", req, msgs)
        self._last_q, self._last_q_t = out.copy(), t
        self._record("joints", req, out, "clamped" if msgs else "ok", msgs)
        return CheckResult(out, bool(msgs), msgs)

    def _tip_problems(self, q: NDArray[np.float64]) -> list[str]:
        from s2r.robot.kinematics import pusher_fk

        c = self.config
        p = self.base_to_world(pusher_fk(q, c.tcp_offset_m)[:3, 3])
        lo, hi = self.tip_bounds()
        out = []
        for i, ax in enumerate("xyz"):
            if p[i] < lo[i] - 1e-9 or p[i] > hi[i] + 1e-9:
                out.append(f"pusher tip {ax} = {p[i]:.4f} m (world, from FK) outside [{lo[i]:.4f}, {hi[i]:.4f}] m")
        pb = self.world_to_base(p)
        r = math.hypot(pb[0], pb[1])
        if r < c.min_base_radius_m - 1e-9:
            out.append(f"pusher tip {r:.4f} m from the base axis (FK) < minimum {c.min_base_radius_m:.4f} m")
        return out
