"""Scripted perturbations of the Push-L blocks: the paper's four human perturbations.

A :class:`Perturbation` says *what* a person standing at the table would do and *when*;
:func:`plan_perturbation` turns it, for the current state, into new block poses; the
synthetic twin applies them in its physics (:meth:`s2r.loop.synthetic.SyntheticTable.place_blocks`,
both ``physics="pushl"`` and ``"mujoco"``), the plain simulation in
:class:`policy.pushl.env.PushLEnv` (:func:`place_blocks_in_env`), and on a real or playback
table the loop only tells the operator (:class:`OperatorPrompter`). The loop then sees the
moved blocks only through the cameras and perception.

Every kind is defined in the ``world`` frame (metres, radians; magnitudes given in mm and
degrees), so it means the same on any rig whatever its sim mapping. Notation: ``c_b`` the
centre of gravity of block ``b`` in world (the simulation's centre of gravity,
:data:`transforms.blocks.BLOCKS` ``cog``, mapped to world), ``o`` the other block, ``p`` the
pusher tip (x, y) now and ``p_prev`` one control step earlier; ``mm`` a distance (mm),
``deg`` a turn (degrees, counter-clockwise seen from above, about world +z) of the moved
block about its own centre of gravity. A block's new pose is: its centre of gravity moved
by the displacement ``d``, its yaw increased by ``deg``.

``separate`` (block ``b``, default the block nearest the pusher; mm default 80, deg 0)
    ``d = mm * (c_b - c_o) / |c_b - c_o|``: block ``b`` moves straight away from the other
    block.
``along`` (block ``b``, default nearest the pusher; mm default 60, may be negative; deg 0)
    ``d = mm * u`` with ``u`` the pusher's direction of travel, ``(p - p_prev) / |p - p_prev|``
    (when the pusher moved less than 1 mm in the last step: ``(c_b - p) / |c_b - p|``): the
    block is moved along the pusher's path, ahead of it for mm > 0 (the pusher loses its
    contact), back towards it for mm < 0.
``squeeze`` (both blocks; mm default 40; deg 0)
    each block moves ``mm / 2`` towards the other's centre of gravity (their centres of
    gravity end ``mm`` closer); both turn by ``deg``.
``far`` (block ``b``, default nearest the pusher; deg 0; optional x, y in mm)
    the block is relocated (yaw kept, plus ``deg``) so that its centre of gravity lands on
    ``(x, y)`` (world, mm) when given; otherwise on the point of a 10 mm world grid over the
    arena farthest from its current centre of gravity at which the block keeps
    :data:`FAR_WALL_CLEARANCE_M` (a pusher's width) from every wall, so the pusher can still
    get round it (ties: the first in grid order, x then y ascending).

Placement rule: a perturbed block is never placed inside the other block, the pusher or a
wall: every block must keep :data:`CLEARANCE_M` (1 mm) from the other block, the pusher's
disc and the walls' inner faces. When the full displacement (and turn) of ``separate``,
``along`` or ``squeeze`` would break that, the largest fraction ``t`` in 1, 0.95, ..., 0.05
of both that keeps it is applied (``applied_mm`` / ``applied_deg`` in the event say so);
when none does (e.g. ``squeeze`` of blocks already touching), or when a ``far`` destination
is not free, the perturbation waits, as a person would: it is tried again after each
following step (``due_step`` is the trigger's step, ``step`` the one it was applied after);
one never placed is reported with ``applied: false`` and the reason. What cannot be right on any state (an unknown kind or key, a
magnitude out of range, ``block`` given to ``squeeze``, ``x`` / ``y`` outside the arena) is
refused when the spec is parsed (:func:`parse_perturbation`), with one line.

Trigger: ``KIND@STEP`` applies the perturbation after control step ``STEP`` (1-based) has
been executed, so the first frame that can see it is the one of step ``STEP + 1``;
``KIND@rR`` (``R`` in (0, 1)) applies it after the first step whose score (reward, SPEC 3)
reaches ``R``: on the twin the true score, on a real table the perceived one.

Recovery (:func:`recovery_report`): with ``r_before`` the score at the trigger step (just
before the perturbation), the steps until recovery are the control steps after the
perturbation until the first step whose score is back to at least ``r_before`` (or the task
succeeds); 0 when the perturbation did not lower the score, None when it never recovered.
``success_by_end`` is the episode's success. Perception re-acquisition (twin only): the
frames after the perturbation until the perceived pose of each moved block is within
:data:`REACQUIRE_TOL_MM` / :data:`REACQUIRE_TOL_DEG` of its true pose (1 = the first frame
that can see the change already has it).

Params grammar (``--perturb``, repeatable)::

    KIND@TRIGGER[:KEY=VALUE[,KEY=VALUE...]]
    KIND     separate | along | squeeze | far
    TRIGGER  STEP (integer >= 1) | rR (score threshold, 0 < R < 1)
    KEY      block (L0 | L1; not for squeeze), mm (separate/along/squeeze), deg (all),
             x, y (far only, both or neither; world mm)

e.g. ``separate@40``, ``along@r0.5:block=L1,mm=-50``, ``squeeze@60:mm=30,deg=10``,
``far@r0.4:x=-120,y=100``.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import asdict, dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import shapely.geometry as sg
from numpy.typing import ArrayLike, NDArray

from policy.pushl.task import WALL_RADIUS, WALLS, evaluate_poses
from transforms.blocks import BLOCK_NAMES, BLOCKS, PUSHER_RADIUS, outline_at
from transforms.sim_mapping import SimMapping, wrap_angle

log = logging.getLogger("s2r.loop")

KINDS: tuple[str, ...] = ("separate", "along", "squeeze", "far")
#: Default distance (mm) of the kinds that take one.
DEFAULT_MM: dict[str, float] = {"separate": 80.0, "along": 60.0, "squeeze": 40.0}
#: Largest |mm| accepted (the arena is ~500 mm wide).
MAX_MM = 300.0
#: Least gap (m) a placed block keeps from the other block, the pusher and the walls.
CLEARANCE_M = 0.001
#: Least gap (m) a block relocated by ``far`` keeps from the walls (a pusher's diameter).
FAR_WALL_CLEARANCE_M = 2 * PUSHER_RADIUS * 0.001
#: Grid spacing (m) of ``far``'s candidate destinations.
FAR_GRID_M = 0.010
#: Tolerances of "perception has re-acquired the block" (world mm / degrees).
REACQUIRE_TOL_MM = 5.0
REACQUIRE_TOL_DEG = 3.0
#: Fractions tried when the full displacement is not free.
_FRACTIONS = tuple(np.round(np.arange(1.0, 0.0, -0.05), 2))

_ALLOWED = {
    "separate": {"block", "mm", "deg"},
    "along": {"block", "mm", "deg"},
    "squeeze": {"mm", "deg"},
    "far": {"block", "deg", "x", "y"},
}


class PerturbationSpecError(ValueError):
    """A perturbation spec that is wrong on any state (the message is one line)."""


@dataclass(frozen=True)
class Perturbation:
    """One scripted perturbation (see the module doc for each kind's exact definition).

    Attributes:
        kind: ``separate``, ``along``, ``squeeze`` or ``far``.
        step: apply after this control step (1-based); None with ``min_reward``.
        min_reward: apply after the first step whose score reaches this (0 < r < 1).
        block: the moved block (``L0`` / ``L1``); None: the block nearest the pusher
            (``squeeze`` moves both and takes none).
        mm: displacement (mm, world); None: the kind's default (:data:`DEFAULT_MM`).
        deg: turn of each moved block about its centre of gravity (degrees, CCW from above).
        to_mm: ``far`` only: the destination of the centre of gravity (world x, y in mm).
    """

    kind: str
    step: int | None = None
    min_reward: float | None = None
    block: str | None = None
    mm: float | None = None
    deg: float = 0.0
    to_mm: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        check_perturbation(self)

    @property
    def distance_mm(self) -> float | None:
        """The displacement (mm) this spec asks for (None for ``far``)."""
        return None if self.kind == "far" else (DEFAULT_MM[self.kind] if self.mm is None else float(self.mm))

    @property
    def trigger(self) -> str:
        return f"step {self.step}" if self.step is not None else f"score >= {self.min_reward:g}"

    def text(self) -> str:
        """The spec in the ``--perturb`` grammar."""
        t = str(self.step) if self.step is not None else f"r{self.min_reward:g}"
        kv = []
        if self.block:
            kv.append(f"block={self.block}")
        if self.mm is not None:
            kv.append(f"mm={self.mm:g}")
        if self.deg:
            kv.append(f"deg={self.deg:g}")
        if self.to_mm is not None:
            kv += [f"x={self.to_mm[0]:g}", f"y={self.to_mm[1]:g}"]
        return f"{self.kind}@{t}" + (":" + ",".join(kv) if kv else "")

    def describe(self) -> str:
        """A sentence for the operator / the log."""
        who = "both blocks" if self.kind == "squeeze" else (f"block {self.block}" if self.block else "the block nearest the pusher")
        d = self.distance_mm
        if self.kind == "separate":
            what = f"move {who} {d:g} mm straight away from the other block"
        elif self.kind == "along":
            what = f"move {who} {d:g} mm along the pusher's direction of travel"
        elif self.kind == "squeeze":
            what = f"push {who} {d:g} mm closer together"
        else:
            what = f"relocate {who} to " + (f"world ({self.to_mm[0]:g}, {self.to_mm[1]:g}) mm" if self.to_mm
                                             else "a distant free spot")
        if self.deg:
            what += f", turned {self.deg:g} deg counter-clockwise"
        return what


def check_perturbation(p: Perturbation) -> None:
    """Refuse a spec that is wrong on any state (raises :class:`PerturbationSpecError`)."""
    if p.kind not in KINDS:
        raise PerturbationSpecError(f"unknown kind {p.kind!r}: expected one of {', '.join(KINDS)}")
    if (p.step is None) == (p.min_reward is None):
        raise PerturbationSpecError("give exactly one trigger: a control step or a score threshold")
    if p.step is not None and (not isinstance(p.step, (int, np.integer)) or p.step < 1):
        raise PerturbationSpecError(f"the trigger step must be an integer >= 1, got {p.step!r}")
    if p.min_reward is not None and not (0.0 < p.min_reward < 1.0):
        raise PerturbationSpecError(f"the score trigger must be in (0, 1), got {p.min_reward!r}")
    if p.kind == "squeeze" and p.block is not None:
        raise PerturbationSpecError("squeeze moves both blocks: it takes no block")
    if p.block is not None and p.block not in BLOCK_NAMES:
        raise PerturbationSpecError(f"block must be one of {', '.join(BLOCK_NAMES)}, got {p.block!r}")
    if p.kind == "far" and p.mm is not None:
        raise PerturbationSpecError("far takes a destination (x, y in mm), not mm")
    if p.kind != "far" and p.to_mm is not None:
        raise PerturbationSpecError(f"{p.kind} takes no destination (x, y): only far does")
    if p.mm is not None:
        lo = -MAX_MM if p.kind == "along" else 0.0
        if not (math.isfinite(p.mm) and lo <= p.mm <= MAX_MM and p.mm != 0.0):
            rng = f"[-{MAX_MM:g}, {MAX_MM:g}], not 0" if p.kind == "along" else f"(0, {MAX_MM:g}]"
            raise PerturbationSpecError(f"{p.kind}: mm must be in {rng}, got {p.mm:g}")
    if not (math.isfinite(p.deg) and -180.0 <= p.deg <= 180.0):
        raise PerturbationSpecError(f"deg must be in [-180, 180], got {p.deg:g}")
    if p.to_mm is not None:
        x, y = p.to_mm
        if not all(math.isfinite(v) for v in (x, y)):
            raise PerturbationSpecError("far: x and y must be finite mm")


def parse_perturbation(text: str) -> Perturbation:
    """Parse ``KIND@TRIGGER[:KEY=VALUE,...]`` (see the module doc); one-line errors."""
    s = str(text).strip()
    m = re.fullmatch(r"([A-Za-z_]+)@([^:]*)(?::(.*))?", s)
    if not m:
        raise PerturbationSpecError(f"{text!r}: expected KIND@STEP[:KEY=VALUE,...], e.g. separate@40 or far@r0.5:block=L0")
    kind, trig, params = m.group(1).lower(), m.group(2).strip(), m.group(3)
    if kind not in KINDS:
        raise PerturbationSpecError(f"{text!r}: unknown kind {kind!r}: expected one of {', '.join(KINDS)}")
    step = reward = None
    if re.fullmatch(r"\d+", trig):
        step = int(trig)
    elif re.fullmatch(r"[rR]\s*[-+0-9.eE]+", trig):
        try:
            reward = float(trig[1:])
        except ValueError:
            raise PerturbationSpecError(f"{text!r}: the score trigger must be rR with 0 < R < 1, got {trig!r}") from None
    else:
        raise PerturbationSpecError(f"{text!r}: the trigger must be a control step (integer >= 1) or rR "
                                    f"(a score threshold, 0 < R < 1), got {trig!r}")
    kw: dict[str, Any] = {}
    seen: set[str] = set()
    if params is not None:
        items = [i.strip() for i in params.split(",")]
        if not any(items):
            raise PerturbationSpecError(f"{text!r}: nothing after ':' (expected KEY=VALUE,...)")
        for item in items:
            if "=" not in item:
                raise PerturbationSpecError(f"{text!r}: {item!r} is not KEY=VALUE")
            key, val = (t.strip() for t in item.split("=", 1))
            key = key.lower()
            if key not in {"block", "mm", "deg", "x", "y"}:
                raise PerturbationSpecError(f"{text!r}: unknown key {key!r}; {kind} takes {', '.join(sorted(_ALLOWED[kind]))}")
            if key not in _ALLOWED[kind]:
                raise PerturbationSpecError(f"{text!r}: {kind} takes {', '.join(sorted(_ALLOWED[kind]))}, not {key}")
            if key in seen:
                raise PerturbationSpecError(f"{text!r}: {key} given twice")
            seen.add(key)
            if key == "block":
                kw["block"] = val.upper()
                continue
            try:
                v = float(val)
            except ValueError:
                raise PerturbationSpecError(f"{text!r}: {key} must be a number, got {val!r}") from None
            if not math.isfinite(v):
                raise PerturbationSpecError(f"{text!r}: {key} must be finite, got {val!r}")
            kw[key] = v
    if ("x" in kw) != ("y" in kw):
        raise PerturbationSpecError(f"{text!r}: far needs both x and y (world mm), or neither")
    to = (kw.pop("x"), kw.pop("y")) if "x" in kw else None
    try:
        return Perturbation(kind, step=step, min_reward=reward, block=kw.get("block"), mm=kw.get("mm"),
                            deg=kw.get("deg", 0.0), to_mm=to)
    except PerturbationSpecError as exc:
        raise PerturbationSpecError(f"{text!r}: {exc}") from None


def check_against(specs: Sequence[Perturbation], max_steps: int, mapping: SimMapping | None = None) -> None:
    """Refuse specs that cannot apply in a run of ``max_steps`` steps and, given the rig's
    ``mapping``, a ``far`` destination outside its arena (raises :class:`PerturbationSpecError`)."""
    for p in specs:
        if p.step is not None and p.step >= max_steps:
            raise PerturbationSpecError(f"{p.text()!r}: step {p.step} is not before the last step ({max_steps}): "
                                        "it would never be seen")
        if p.to_mm is not None and mapping is not None:
            uv = mapping.world_to_sim_xy(np.asarray(p.to_mm) * 1e-3)
            lo, hi = _arena_inner_sim()
            if not (lo < uv[0] < hi and lo < uv[1] < hi):
                raise PerturbationSpecError(f"{p.text()!r}: destination ({p.to_mm[0]:g}, {p.to_mm[1]:g}) mm is outside "
                                            "the arena")


# --- geometry (world frame) -------------------------------------------------------------
def _arena_inner_sim() -> tuple[float, float]:
    """The walls' inner faces (sim units): the free square is (lo, hi)^2."""
    lo = min(c for seg in WALLS for pt in seg for c in pt) + WALL_RADIUS
    hi = max(c for seg in WALLS for pt in seg for c in pt) - WALL_RADIUS
    return lo, hi


def cog_world(mapping: SimMapping, name: str, pose_sim: ArrayLike) -> NDArray[np.float64]:
    """Centre of gravity (x, y) in world (m) of block ``name`` at sim pose (u, v, theta)."""
    u, v, th = np.asarray(pose_sim, dtype=float).reshape(3)
    c, s = math.cos(th), math.sin(th)
    g = BLOCKS[name].cog
    return mapping.sim_to_world_xy([u + c * g[0] - s * g[1], v + s * g[0] + c * g[1]])


def moved_pose(mapping: SimMapping, name: str, pose_sim: ArrayLike, d_world: ArrayLike, turn: float) -> NDArray[np.float64]:
    """The sim pose of block ``name`` after moving its centre of gravity by ``d_world`` (m)
    and turning it by ``turn`` (rad, CCW about world +z) about its centre of gravity."""
    p = np.asarray(pose_sim, dtype=float).reshape(3)
    c_new = cog_world(mapping, name, p) + np.asarray(d_world, dtype=float)
    th = float(p[2] + turn)  # the mapping has no reflection: a world turn is the same sim turn
    c, s = math.cos(th), math.sin(th)
    g = BLOCKS[name].cog
    cu, cv = mapping.world_to_sim_xy(c_new)
    return np.array([cu - (c * g[0] - s * g[1]), cv - (s * g[0] + c * g[1]), th])


def _block_poly(mapping: SimMapping, name: str, pose_sim: ArrayLike) -> sg.Polygon:
    return sg.Polygon(mapping.sim_to_world_xy(outline_at(name, pose_sim)))


def placement_problem(mapping: SimMapping, poses_sim: Mapping[str, ArrayLike], pusher_sim: ArrayLike,
                      moved: Iterable[str], wall_clearance_m: float = CLEARANCE_M) -> str | None:
    """Why the block poses (sim) are not a valid placement of the ``moved`` blocks (inside
    the other block, the pusher or a wall, with :data:`CLEARANCE_M`), or None."""
    polys = {b: _block_poly(mapping, b, poses_sim[b]) for b in BLOCK_NAMES}
    lo, hi = _arena_inner_sim()
    arena = sg.Polygon(mapping.sim_to_world_xy([[lo, lo], [hi, lo], [hi, hi], [lo, hi]]))
    free = arena.buffer(-wall_clearance_m, join_style=2)
    pusher = sg.Point(mapping.sim_to_world_xy(np.asarray(pusher_sim, dtype=float)[:2])).buffer(
        PUSHER_RADIUS * mapping.scale, 64)
    moved = list(moved)
    for b in moved:
        o = BLOCK_NAMES[1 - BLOCK_NAMES.index(b)]
        if not free.contains(polys[b]):
            return f"block {b} would be inside a wall (or within {wall_clearance_m * 1e3:g} mm of one)"
        if polys[b].distance(polys[o]) < CLEARANCE_M:
            return f"block {b} would be inside block {o}"
        if polys[b].distance(pusher) < CLEARANCE_M:
            return f"block {b} would be inside the pusher"
    return None


def _nearest_block(mapping: SimMapping, state: NDArray[np.float64]) -> str:
    p = mapping.sim_to_world_xy(state[6:8])
    d = [_block_poly(mapping, b, state[3 * k : 3 * k + 3]).distance(sg.Point(p)) for k, b in enumerate(BLOCK_NAMES)]
    return BLOCK_NAMES[int(np.argmin(d))]


@dataclass
class PerturbationEvent:
    """One perturbation as applied (or not): what the run's JSON and recording mark.

    Poses are world (x mm, y mm, yaw deg) per block; ``score_*`` the (true on the twin)
    reward (SPEC 3) just before / just after. Recovery fields are filled in at the end of
    the episode (:func:`recovery_report`)."""

    spec: str
    kind: str
    description: str
    trigger: str
    #: The control step after which it was applied (None: never applied).
    step: int | None
    applied: bool
    blocks: list[str]
    reason: str = ""
    requested_mm: float | None = None
    applied_mm: float | None = None
    requested_deg: float = 0.0
    applied_deg: float = 0.0
    moved_mm: dict[str, float] = field(default_factory=dict)
    poses_before: dict[str, list[float]] = field(default_factory=dict)
    poses_after: dict[str, list[float]] = field(default_factory=dict)
    score_before: float | None = None
    score_after: float | None = None
    operator: bool = False
    #: The step whose end first met the trigger (== step unless the placement had to wait).
    due_step: int | None = None
    recovery_steps: int | None = None
    recovered: bool | None = None
    success_by_end: bool | None = None
    reacquire_frames: dict[str, int | None] = field(default_factory=dict)
    #: New block poses (sim units) to place (not in the JSON).
    new_poses_sim: dict[str, NDArray[np.float64]] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("new_poses_sim")
        return d


def _pose_mm_deg(mapping: SimMapping, pose_sim: ArrayLike) -> list[float]:
    x, y, yaw = mapping.sim_to_world_pose2d(np.asarray(pose_sim, dtype=float))
    return [round(float(x) * 1e3, 3), round(float(y) * 1e3, 3), round(math.degrees(float(yaw)), 3)]


def plan_perturbation(spec: Perturbation, state_sim: ArrayLike, mapping: SimMapping | None = None,
                      prev_pusher_sim: ArrayLike | None = None, step: int = 0) -> PerturbationEvent:
    """The new block poses for ``spec`` at the state (8,) (sim units; the pusher is
    ``state[6:8]``, and ``prev_pusher_sim`` its position one control step earlier).

    Returns the event; ``event.applied`` False (with ``reason``) when no valid placement
    exists; ``event.new_poses_sim`` the sim poses of the moved blocks."""
    mapping = mapping or SimMapping()
    s = np.asarray(state_sim, dtype=float).reshape(8)
    poses = {b: s[3 * k : 3 * k + 3].copy() for k, b in enumerate(BLOCK_NAMES)}
    pusher = s[6:8]
    if spec.kind == "squeeze":
        moved = list(BLOCK_NAMES)
    else:
        moved = [spec.block or _nearest_block(mapping, s)]
    turn = math.radians(spec.deg)
    ev = PerturbationEvent(spec=spec.text(), kind=spec.kind, description=spec.describe(), trigger=spec.trigger,
                           step=step, applied=False, blocks=moved, requested_mm=spec.distance_mm,
                           requested_deg=spec.deg, score_before=float(evaluate_poses(s[:6].reshape(2, 3))["reward"]),
                           poses_before={b: _pose_mm_deg(mapping, poses[b]) for b in BLOCK_NAMES})
    cogs = {b: cog_world(mapping, b, poses[b]) for b in BLOCK_NAMES}

    def finish(new: dict[str, NDArray[np.float64]], frac: float | None) -> PerturbationEvent:
        ev.applied = True
        ev.new_poses_sim = new
        after = dict(poses) | new
        ev.poses_after = {b: _pose_mm_deg(mapping, after[b]) for b in BLOCK_NAMES}
        ev.moved_mm = {b: round(float(np.linalg.norm(cog_world(mapping, b, new[b]) - cogs[b])) * 1e3, 3) for b in new}
        if frac is not None:
            ev.applied_mm = None if ev.requested_mm is None else round(ev.requested_mm * frac, 6)
            ev.applied_deg = round(spec.deg * frac, 6)
            if frac < 1.0:
                ev.reason = (f"shortened to {frac:.0%} of the requested motion: the full one would place a block "
                             "inside the other block, the pusher or a wall")
        else:
            ev.applied_deg = spec.deg
        ev.score_after = float(evaluate_poses(np.concatenate([after[b] for b in BLOCK_NAMES]).reshape(2, 3))["reward"])
        return ev

    if spec.kind == "far":
        b = moved[0]
        if spec.to_mm is not None:
            cands = [np.asarray(spec.to_mm, dtype=float) * 1e-3]
            wall = CLEARANCE_M
        else:
            lo, hi = _arena_inner_sim()
            corners = mapping.sim_to_world_xy([[lo, lo], [hi, lo], [hi, hi], [lo, hi]])
            xs = np.arange(np.floor(corners[:, 0].min() / FAR_GRID_M), np.ceil(corners[:, 0].max() / FAR_GRID_M) + 1) * FAR_GRID_M
            ys = np.arange(np.floor(corners[:, 1].min() / FAR_GRID_M), np.ceil(corners[:, 1].max() / FAR_GRID_M) + 1) * FAR_GRID_M
            grid = np.array([[x, y] for x in xs for y in ys])
            dist = np.linalg.norm(grid - cogs[b], axis=1)
            order = np.argsort(-dist, kind="stable")
            cands = [grid[i] for i in order]
            wall = FAR_WALL_CLEARANCE_M
        for c in cands:
            new = {b: moved_pose(mapping, b, poses[b], c - cogs[b], turn)}
            if placement_problem(mapping, dict(poses) | new, pusher, moved, wall) is None:
                return finish(new, None)
        ev.reason = ("the destination is not free: " + str(placement_problem(mapping, dict(poses) | new, pusher, moved, wall))
                     if spec.to_mm is not None else "no free spot in the arena")
        return ev

    mm = float(spec.distance_mm) * 1e-3
    if spec.kind == "separate":
        b = moved[0]
        o = BLOCK_NAMES[1 - BLOCK_NAMES.index(b)]
        u = cogs[b] - cogs[o]
        disp = {b: mm * u / max(np.linalg.norm(u), 1e-12)}
    elif spec.kind == "along":
        b = moved[0]
        p = mapping.sim_to_world_xy(pusher)
        u = None
        if prev_pusher_sim is not None:
            u = p - mapping.sim_to_world_xy(np.asarray(prev_pusher_sim, dtype=float))
            if np.linalg.norm(u) < 1e-3:
                u = None
        if u is None:
            u = cogs[b] - p
        disp = {b: mm * u / max(np.linalg.norm(u), 1e-12)}
    else:  # squeeze
        u = cogs["L1"] - cogs["L0"]
        u = u / max(np.linalg.norm(u), 1e-12)
        disp = {"L0": 0.5 * mm * u, "L1": -0.5 * mm * u}
    problem = None
    for frac in _FRACTIONS:
        new = {b: moved_pose(mapping, b, poses[b], frac * disp[b], frac * turn) for b in moved}
        problem = placement_problem(mapping, dict(poses) | new, pusher, moved)
        if problem is None:
            return finish(new, float(frac))
    ev.reason = f"not applied: even 5% of the motion fails ({problem})"
    return ev


def place_blocks_in_env(env: Any, new_poses_sim: Mapping[str, ArrayLike]) -> None:
    """Teleport blocks of a :class:`policy.pushl.env.PushLEnv` (pymunk) to sim poses, at rest
    (angle, then body origin; the pusher is not touched; no physics step)."""
    for name, pose in new_poses_sim.items():
        body = env.blocks[BLOCK_NAMES.index(name)]
        u, v, th = (float(x) for x in np.asarray(pose, dtype=float).reshape(3))
        body.angle = th
        body.position = (u, v)
        body.velocity = (0.0, 0.0)
        body.angular_velocity = 0.0
        env.space.reindex_shapes_for_body(body)


class PerturbationSchedule:
    """Fires each spec once, from its trigger on, until it could be applied.

    ``due(step, state_sim)`` after control step ``step`` (1-based), with the state (8,)
    (sim units) at its end: the specs (index, spec) whose trigger has been reached and that
    are not applied yet; the caller calls :meth:`applied` for each it could apply. A spec
    whose placement is impossible at its trigger stays due and is tried again after each
    following step, as a person would wait for room (``due_since`` keeps its trigger step)."""

    def __init__(self, specs: Sequence[Perturbation]) -> None:
        self.specs = list(specs)
        self.reset()

    def reset(self) -> None:
        self.due_since: list[int | None] = [None] * len(self.specs)
        self.done = [False] * len(self.specs)
        self.last_reason: list[str] = [""] * len(self.specs)

    def due(self, step: int, state_sim: ArrayLike) -> list[tuple[int, Perturbation]]:
        out = []
        reward = None
        for i, p in enumerate(self.specs):
            if self.done[i]:
                continue
            if self.due_since[i] is None:
                if p.step is not None:
                    hit = step >= p.step
                else:
                    if reward is None:
                        reward = float(evaluate_poses(np.asarray(state_sim, dtype=float)[:6].reshape(2, 3))["reward"])
                    hit = reward >= p.min_reward
                if not hit:
                    continue
                self.due_since[i] = step
            out.append((i, p))
        return out

    def applied(self, i: int) -> None:
        self.done[i] = True

    def failed(self, i: int, reason: str) -> bool:
        """Note that spec ``i`` could not be placed; True the first time (to log it once)."""
        first = not self.last_reason[i]
        self.last_reason[i] = reason
        return first

    def leftovers(self) -> list[PerturbationEvent]:
        """Events of the specs never applied (trigger not reached, or never placeable)."""
        out = []
        for i, p in enumerate(self.specs):
            if not self.done[i]:
                ev = not_reached(p)
                if self.due_since[i] is not None:
                    ev.due_step = self.due_since[i]
                    ev.reason = f"never placeable from its trigger on (last: {self.last_reason[i]})"
                out.append(ev)
        return out


def apply_due(sched: PerturbationSchedule, step: int, state_sim: NDArray[np.float64], mapping: SimMapping,
              prev_pusher_sim: ArrayLike | None, place: Any) -> list[PerturbationEvent]:
    """Plan and apply (``place(new_poses_sim)``) every due spec after ``step``, in order;
    returns the events of those applied. ``state_sim`` (8,) is the true state; ``place``
    returns the state after placing."""
    events = []
    state = np.asarray(state_sim, dtype=float)
    for i, p in sched.due(step, state):
        ev = plan_perturbation(p, state, mapping, prev_pusher_sim, step)
        ev.due_step = sched.due_since[i]
        if ev.applied:
            state = np.asarray(place(ev.new_poses_sim), dtype=float)
            sched.applied(i)
            events.append(ev)
            log.info("perturbation %s applied after step %d: %s", p.text(), step, ev.description)
        elif sched.failed(i, ev.reason):
            log.warning("perturbation %s due after step %d: %s; trying again after each step", p.text(), step, ev.reason)
    return events


def recovery_report(events: Sequence[PerturbationEvent], rewards: Sequence[float], successes: Sequence[bool],
                    perceived: Sequence[ArrayLike] | None = None, truth_at_capture: Sequence[ArrayLike] | None = None,
                    mapping: SimMapping | None = None) -> None:
    """Fill in each applied event's recovery fields (see the module doc), in place.

    ``rewards[i]`` / ``successes[i]``: the score and success at the end of step ``i + 1``
    (the episode's success is whether any step succeeded); ``perceived[i]`` /
    ``truth_at_capture[i]``: the perceived state (8,) of step ``i + 1`` and the true one
    when its frame was captured (sim units)."""
    mapping = mapping or SimMapping()
    r = [float(x) for x in rewards]
    ok_at = [bool(x) for x in successes]
    success = any(ok_at)
    for ev in events:
        ev.success_by_end = success
        if not ev.applied:
            continue
        k = int(ev.step)  # perturbed after step k; rewards[k] is step k + 1
        before = ev.score_before if ev.score_before is not None else 0.0
        if ev.score_after is not None and ev.score_after >= before:
            ev.recovery_steps, ev.recovered = 0, True
        else:
            ev.recovery_steps = None
            for j in range(k, len(r)):
                if r[j] >= before - 1e-9 or ok_at[j]:
                    ev.recovery_steps = j - k + 1
                    break
            ev.recovered = ev.recovery_steps is not None
        if perceived is not None and truth_at_capture is not None:
            ev.reacquire_frames = {b: reacquire_frames(b, k, perceived, truth_at_capture, mapping) for b in ev.blocks}


def reacquire_frames(block: str, k: int, perceived: Sequence[ArrayLike], truth: Sequence[ArrayLike],
                     mapping: SimMapping, tol_mm: float = REACQUIRE_TOL_MM, tol_deg: float = REACQUIRE_TOL_DEG) -> int | None:
    """Frames after a perturbation applied after step ``k`` until the perceived pose of
    ``block`` is within tolerance of the truth (1: the first frame after it), or None."""
    j = BLOCK_NAMES.index(block)
    for i in range(k, len(perceived)):
        if truth[i] is None:
            return None
        p, t = np.asarray(perceived[i], dtype=float), np.asarray(truth[i], dtype=float)
        d = np.linalg.norm(p[3 * j : 3 * j + 2] - t[3 * j : 3 * j + 2]) * mapping.scale * 1e3
        a = abs(math.degrees(wrap_angle(p[3 * j + 2] - t[3 * j + 2])))
        if d <= tol_mm and a <= tol_deg:
            return i - k + 1
    return None


def not_reached(spec: Perturbation) -> PerturbationEvent:
    """The event of a spec whose trigger never came (the episode ended first)."""
    return PerturbationEvent(spec=spec.text(), kind=spec.kind, description=spec.describe(), trigger=spec.trigger,
                             step=None, applied=False, blocks=[] if spec.kind != "squeeze" else list(BLOCK_NAMES),
                             reason="the episode ended (success or the step limit) before the trigger",
                             requested_mm=spec.distance_mm, requested_deg=spec.deg)


def run_plain_episode(policy: Any, specs: Sequence[Perturbation] = (), seed: int | None = None,
                      init_state: ArrayLike | None = None, max_steps: int = 500) -> dict[str, Any]:
    """One episode in the plain simulation (:class:`policy.pushl.env.PushLEnv`, no cameras)
    with the perturbations applied to its pymunk bodies: the closed loop with perfect
    perception and an ideal pusher. The policy plans exactly as in the loop
    (:class:`s2r.loop.plan.Planner`, from the true state; the rest of a chunk is executed
    after a perturbation, as on the table). Stops on success.

    Returns ``success``, ``steps``, ``max_reward``, ``final_reward`` and ``perturbations``
    (event dicts, recovery filled in)."""
    from policy.pushl.env import PushLEnv
    from policy.pushl.task import observation_from_state
    from s2r.loop.plan import Planner

    mapping = SimMapping()
    env = PushLEnv()
    env.reset(seed=seed, state=init_state)
    planner = Planner(policy)
    planner.reset()
    sched = PerturbationSchedule(specs)
    events: list[PerturbationEvent] = []
    rewards: list[float] = []
    succ: list[bool] = []
    state = env.get_state()
    for step in range(1, max_steps + 1):
        target = planner.target(state, observation_from_state(state))
        prev_pusher = state[6:8].copy()
        _, reward, success, _, _ = env.step(target)
        state = env.get_state()
        rewards.append(float(reward))
        succ.append(bool(success))
        if success:
            break
        def place(new: Mapping[str, ArrayLike]) -> NDArray[np.float64]:
            place_blocks_in_env(env, new)
            return env.get_state()

        events += apply_due(sched, step, state, mapping, prev_pusher, place)
        state = env.get_state()
    events += sched.leftovers()
    recovery_report(events, rewards, succ)
    return {
        "success": any(succ),
        "steps": len(rewards),
        "max_reward": max(rewards, default=0.0),
        "final_reward": rewards[-1] if rewards else 0.0,
        "perturbations": [e.to_dict() for e in events],
    }


class OperatorPrompter:
    """``after_step`` hook of a real or playback table: at each spec's trigger (step, or the
    perceived score) it tells the operator what to do (a warning on the log and stderr,
    with the target poses planned from the perceived state) and, with ``prompt``, waits for
    Enter before the loop goes on. Nothing is moved by the program."""

    def __init__(self, specs: Sequence[Perturbation], mapping: SimMapping, prompt: bool = False,
                 stream: Any = None, ask: Any = input) -> None:
        import sys

        self.sched = PerturbationSchedule(specs)
        self.mapping, self.prompt, self.ask = mapping, prompt, ask
        self.stream = stream or sys.stderr
        self.events: list[PerturbationEvent] = []
        self._prev: NDArray[np.float64] | None = None

    def __call__(self, rec: Any) -> list[PerturbationEvent]:
        state = np.asarray(rec.perceived_state, dtype=float)
        out = []
        for i, p in self.sched.due(rec.step, state):
            ev = plan_perturbation(p, state, self.mapping, self._prev, rec.step)
            ev.due_step, ev.operator = self.sched.due_since[i], True
            where = "; ".join(f"{b} to ({ev.poses_after[b][0]:.0f}, {ev.poses_after[b][1]:.0f}) mm, yaw "
                              f"{ev.poses_after[b][2]:.0f} deg" for b in ev.blocks) if ev.applied else ev.reason
            msg = f"operator: perturb now ({p.text()}, after step {rec.step}): {p.describe()} [{where}]"
            log.info("%s", msg)
            print(f"[s2r run] {msg}", file=self.stream, flush=True)
            if self.prompt:
                self.ask("[s2r run] press Enter once the blocks are moved ")
            ev.applied = True
            ev.reason = "told the operator (the program moves nothing on this table)"
            ev.new_poses_sim = {}
            self.sched.applied(i)
            out.append(ev)
        self.events += out
        self._prev = state[6:8].copy()
        return out

    def report(self, records: Sequence[Any]) -> list[dict[str, Any]]:
        """The events, recovery from the perceived scores (no truth on this table)."""
        evs = self.events + self.sched.leftovers()
        recovery_report(evs, [r.reward for r in records], [r.success for r in records])
        return [e.to_dict() for e in evs]
