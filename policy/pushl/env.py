"""The Push-L simulation (SPEC section 3) on pymunk 7, without gym or pygame.

Frame and units: the sim plane, (u, v) in sim units (1 unit = 1 mm with the
default :class:`transforms.sim_mapping.SimMapping`), workspace [0, 512]^2; an
angle theta (radians) turns +u towards +v. A block pose (u, v, theta) is its
**body origin** (the block frame of :mod:`transforms.blocks`), never its
centre of gravity.

State vector (8,): ``[u0, v0, theta0, u1, v1, theta1, agent_u, agent_v]``
(block L0, block L1, pusher centre). Angles are the raw body angles (not
wrapped) so that a state read back and set again is the same state.

Observation (30,), float64:
    ``obs[0:14]``  L0 keypoints ``transforms.blocks.keypoints_at("L0", pose)``
                   flattened row-major: (k0u, k0v, k1u, k1v, ..., k6u, k6v);
    ``obs[14:28]`` the same for L1;
    ``obs[28:30]`` pusher centre (u, v).

Action: the absolute pusher target (u, v) in sim units. One control step (10 Hz)
runs 10 physics substeps of dt = 0.01 s with the PD law
``v += (100 (a - p) + 20 (0 - v)) dt``.

Scoring (our reading of SPEC section 3, see :func:`evaluate_poses`):
    overlap(j, i) = area(block j ∩ goal i) for the four (block, goal) pairs;
    overlap_i     = overlap(L0, i) + overlap(L1, i)   (goal i covered by either block,
                    so the blocks may swap goals);
    success       = overlap_0 + overlap_1 > 0.9 (area(goal 0) + area(goal 1));
    reward        = clip((overlap_0 / area(goal 0) + overlap_1 / area(goal 1)) / 1.8, 0, 1).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import pymunk
import shapely.geometry as sg
from numpy.typing import ArrayLike, NDArray

from transforms.blocks import (
    BLOCK_NAMES,
    BLOCKS,
    PUSHER_RADIUS,
    TABLE_RGB,
    WORKSPACE_SIZE,
    keypoints_at,
    outline_at,
)

#: The four static walls (endpoints in sim units) and their radius.
WALLS: tuple[tuple[tuple[float, float], tuple[float, float]], ...] = (
    ((5.0, 506.0), (5.0, 5.0)),
    ((5.0, 5.0), (506.0, 5.0)),
    ((506.0, 5.0), (506.0, 506.0)),
    ((5.0, 506.0), (506.0, 506.0)),
)
WALL_RADIUS = 2.0
#: The walls' centre lines (sim units): the arena is [ARENA_LO, ARENA_HI]^2.
ARENA_LO = min(c for seg in WALLS for p in seg for c in p)
ARENA_HI = max(c for seg in WALLS for p in seg for c in p)

#: Length of the state vector and of the observation.
STATE_DIM = 8
OBS_DIM = 30
#: Success threshold on the summed coverage (fraction of the summed goal areas).
SUCCESS_FRACTION = 0.9
#: Divisor of the summed per-goal coverage in the reward.
REWARD_DIVISOR = 1.8


@dataclass(frozen=True)
class PushLConfig:
    """Simulation constants (SPEC section 3); change them only for experiments.

    Attributes:
        sim_hz: physics rate (Hz); each substep is 1 / sim_hz seconds.
        control_hz: action rate (Hz); sim_hz // control_hz substeps per action.
        k_p: PD position gain (1/s^2).
        k_v: PD velocity gain (1/s).
        max_episode_steps: ``step`` reports ``truncated`` once this many steps ran.
        render_size: side of :meth:`PushLEnv.render` images (pixels).
    """

    sim_hz: int = 100
    control_hz: int = 10
    k_p: float = 100.0
    k_v: float = 20.0
    max_episode_steps: int = 500
    render_size: int = 512


def _polygon(name: str, pose: ArrayLike) -> sg.Polygon:
    return sg.Polygon(outline_at(name, pose))


#: Goal polygons and areas (sim units^2), in BLOCK_NAMES order.
GOAL_POSES: tuple[tuple[float, float, float], ...] = tuple(BLOCKS[n].goal for n in BLOCK_NAMES)
GOAL_POLYGONS: tuple[sg.Polygon, ...] = tuple(_polygon(n, BLOCKS[n].goal) for n in BLOCK_NAMES)
GOAL_AREAS: tuple[float, ...] = tuple(float(g.area) for g in GOAL_POLYGONS)


def evaluate_poses(poses: ArrayLike) -> dict[str, Any]:
    """Score block poses (2, 3) = [[u0, v0, theta0], [u1, v1, theta1]] (sim units, rad).

    Returns a dict with ``reward`` (float in [0, 1]), ``success`` (bool),
    ``coverage`` (summed overlap / summed goal area, in [0, 1] unless the blocks
    overlap each other), ``overlaps`` ((2, 2) list, [block j][goal i] areas in
    sim units^2) and ``goal_coverage`` (per goal i: overlap_i / area(goal i)).
    """
    P = np.asarray(poses, dtype=float).reshape(2, 3)
    blocks = [_polygon(n, P[j]) for j, n in enumerate(BLOCK_NAMES)]
    ov = [[float(b.intersection(g).area) for g in GOAL_POLYGONS] for b in blocks]
    per_goal = [ov[0][i] + ov[1][i] for i in range(2)]
    total = per_goal[0] + per_goal[1]
    goal_total = GOAL_AREAS[0] + GOAL_AREAS[1]
    cov_i = [per_goal[i] / GOAL_AREAS[i] for i in range(2)]
    reward = float(np.clip((cov_i[0] + cov_i[1]) / REWARD_DIVISOR, 0.0, 1.0))
    return {
        "reward": reward,
        "success": bool(total > SUCCESS_FRACTION * goal_total),
        "coverage": total / goal_total,
        "overlaps": ov,
        "goal_coverage": cov_i,
    }


def observation_from_state(state: ArrayLike) -> NDArray[np.float64]:
    """The (30,) observation (see module doc) of a state vector (8,)."""
    s = np.asarray(state, dtype=float).reshape(STATE_DIM)
    kp0 = keypoints_at("L0", s[0:3]).reshape(-1)
    kp1 = keypoints_at("L1", s[3:6]).reshape(-1)
    return np.concatenate([kp0, kp1, s[6:8]])


def reset_state(seed: int) -> NDArray[np.float64]:
    """The initial state (8,) that SPEC section 3 draws for ``seed`` (before the settling step).

    Seeds > 50: ``RandomState(seed).randn() * 2 pi - pi`` is the angle of both
    blocks; then, from a fresh ``RandomState(seed)``, scalar draws in this
    order: agent u, agent v = randint(50, 450); L0 u, L0 v, L1 u, L1 v =
    randint(100, 400).

    Seeds <= 50 (blocks pressed to a wall): ``rs = RandomState(seed)``; agent
    u, v = randint(50, 450) as above; then for L0 then L1: u = randint(u_lo,
    u_hi), v = randint(v_lo, v_hi) from the wall's ranges, both blocks at the
    wall's angle (seed 19 has its own ranges). These (u, v) are body origins:
    the angle is set first (the project's convention, not the seed's legacy
    order).
    """
    seed = int(seed)
    if seed > 50:
        angle = float(np.random.RandomState(seed).randn() * 2 * np.pi - np.pi)
        rs = np.random.RandomState(seed)
        au, av = rs.randint(50, 450), rs.randint(50, 450)
        b = [rs.randint(100, 400) for _ in range(4)]
        return np.array([b[0], b[1], angle, b[2], b[3], angle, au, av], dtype=float)
    if seed == 19:
        (ulo, uhi), (vlo, vhi), angle = (60, 450), (430, 450), -math.pi / 2
    else:
        (ulo, uhi), (vlo, vhi), angle = {
            0: ((45, 60), (45, 470), 0.0),
            1: ((455, 470), (45, 470), math.pi / 2),
            2: ((55, 470), (55, 60), math.pi),
            3: ((45, 470), (455, 470), -math.pi / 2),
        }[seed % 4]
    rs = np.random.RandomState(seed)
    au, av = rs.randint(50, 450), rs.randint(50, 450)
    out = []
    for _ in range(2):
        out += [rs.randint(ulo, uhi), rs.randint(vlo, vhi), angle]
    return np.array(out + [au, av], dtype=float)


#: A saved body state: per block (u, v, theta, vu, vv, omega), then agent (u, v, vu, vv).
Snapshot = tuple[float, ...]


class PushLEnv:
    """Push-L in pymunk 7: two L blocks, one kinematic circular pusher, four walls.

    Gymnasium-style API without the gymnasium dependency:
    ``reset(seed) -> (obs, info)``, ``step(action) -> (obs, reward, terminated,
    truncated, info)``. ``terminated`` is success; ``truncated`` is the step
    limit (``config.max_episode_steps``). See the module doc for the state and
    observation layouts.
    """

    def __init__(self, config: PushLConfig | None = None) -> None:
        self.config = config or PushLConfig()
        self.dt = 1.0 / self.config.sim_hz
        self.n_substeps = self.config.sim_hz // self.config.control_hz
        self.steps = 0
        self.seed: int | None = None
        self._rng = np.random.default_rng()
        self._build()

    # ------------------------------------------------------------------ physics
    def _build(self) -> None:
        """(Re)create the space: a fresh space has no contact caches, so episodes repeat exactly."""
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.damping = 0.0
        for a, b in WALLS:
            space.add(pymunk.Segment(space.static_body, a, b, WALL_RADIUS))
        agent = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        agent.position = (256.0, 400.0)
        space.add(agent, pymunk.Circle(agent, PUSHER_RADIUS))
        self.blocks: list[pymunk.Body] = []
        for name in BLOCK_NAMES:
            spec = BLOCKS[name]
            pieces = [[(float(x), float(y)) for x, y in p] for p in spec.pieces]
            moment = sum(pymunk.moment_for_poly(1.0, p) for p in pieces)
            body = pymunk.Body(1.0, moment)
            shapes = [pymunk.Poly(body, p) for p in pieces]
            body.center_of_gravity = (float(spec.cog[0]), float(spec.cog[1]))
            space.add(body, *shapes)
            self.blocks.append(body)
        self.space = space
        self.agent = agent

    def _substep(self, target: tuple[float, float] | None) -> None:
        a = self.agent
        if target is not None:
            k_p, k_v, dt = self.config.k_p, self.config.k_v, self.dt
            p, v = a.position, a.velocity
            a.velocity = (
                v.x + (k_p * (target[0] - p.x) - k_v * v.x) * dt,
                v.y + (k_p * (target[1] - p.y) - k_v * v.y) * dt,
            )
        self.space.step(self.dt)

    def simulate(self, action: ArrayLike) -> None:
        """Advance one control step (10 substeps) towards target ``action`` (u, v); no scoring.

        The fast path for planners; :meth:`step` adds scoring and bookkeeping.
        """
        t = (float(action[0]), float(action[1]))
        for _ in range(self.n_substeps):
            self._substep(t)

    # -------------------------------------------------------------------- state
    def set_state(self, state: ArrayLike) -> None:
        """Set ``[u0, v0, theta0, u1, v1, theta1, agent_u, agent_v]`` (SPEC order of operations).

        Rebuilds the space, then per block: angle, then position (body origin),
        zero velocity; then the agent position (zero velocity); then one physics
        step of dt with no control (it resolves any overlap).
        """
        s = np.asarray(state, dtype=float).reshape(STATE_DIM)
        if not np.all(np.isfinite(s)):
            raise ValueError(f"state must be finite, got {s.tolist()}")
        self._build()
        for j, body in enumerate(self.blocks):
            body.angle = float(s[3 * j + 2])
            body.position = (float(s[3 * j]), float(s[3 * j + 1]))
            body.velocity = (0.0, 0.0)
            body.angular_velocity = 0.0
        self.agent.position = (float(s[6]), float(s[7]))
        self.agent.velocity = (0.0, 0.0)
        self.space.step(self.dt)

    def get_state(self) -> NDArray[np.float64]:
        """The state vector (8,) (body origins, raw angles, pusher centre)."""
        out = []
        for body in self.blocks:
            p = body.position
            out += [p.x, p.y, body.angle]
        p = self.agent.position
        return np.array(out + [p.x, p.y], dtype=float)

    def block_poses(self) -> NDArray[np.float64]:
        """Block poses (2, 3): rows L0, L1 of (u, v, theta), raw angles."""
        return self.get_state()[:6].reshape(2, 3)

    @property
    def agent_pos(self) -> NDArray[np.float64]:
        """Pusher centre (u, v), sim units."""
        p = self.agent.position
        return np.array([p.x, p.y])

    def save(self) -> Snapshot:
        """Fast snapshot of all body states (positions, angles, velocities) for planning."""
        out: list[float] = []
        for b in self.blocks:
            p, v = b.position, b.velocity
            out += [p.x, p.y, b.angle, v.x, v.y, b.angular_velocity]
        p, v = self.agent.position, self.agent.velocity
        out += [p.x, p.y, v.x, v.y]
        return tuple(out)

    def restore(self, snap: Snapshot, fresh: bool = False) -> None:
        """Restore a :meth:`save` snapshot (no settling step).

        pymunk's contact caches (warm-started impulses) are not part of a
        snapshot: stale caches from an unrelated rollout change the next steps
        (~0.5 units over 20 pushing steps), so planners should pass
        ``fresh=True`` (rebuild the space first, ~0.6 ms), which leaves only the
        missing warm start of current contacts (~1e-3 units), and simulate in
        their own env instance, never in the episode's.
        """
        if fresh:
            self._build()
        for j, b in enumerate(self.blocks):
            u, v, th, vu, vv, w = snap[6 * j : 6 * j + 6]
            b.angle = th
            b.position = (u, v)
            b.velocity = (vu, vv)
            b.angular_velocity = w
        u, v, vu, vv = snap[12:16]
        self.agent.position = (u, v)
        self.agent.velocity = (vu, vv)

    # ------------------------------------------------------------------ episode
    def observation(self) -> NDArray[np.float64]:
        """The (30,) observation (see module doc)."""
        return observation_from_state(self.get_state())

    def evaluate(self) -> dict[str, Any]:
        """Score the current block poses (see :func:`evaluate_poses`)."""
        return evaluate_poses(self.block_poses())

    def reset(
        self, seed: int | None = None, state: ArrayLike | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Start an episode from ``seed`` (SPEC reset distribution) or from an explicit ``state``.

        Without either a seed is drawn at random. ``info`` holds ``seed``,
        ``init_state`` (the state given to :meth:`set_state`, before settling),
        ``state`` (after settling) and the scores of :func:`evaluate_poses`.
        """
        if state is None:
            if seed is None:
                seed = int(self._rng.integers(51, 2**31 - 1))
            init = reset_state(seed)
        else:
            init = np.asarray(state, dtype=float).reshape(STATE_DIM)
        self.seed = None if seed is None else int(seed)
        self.set_state(init)
        self.steps = 0
        info = self._info()
        info["seed"] = self.seed
        info["init_state"] = init.copy()
        return self.observation(), info

    def _info(self) -> dict[str, Any]:
        info = self.evaluate()
        info["state"] = self.get_state()
        info["steps"] = self.steps
        return info

    def step(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float64], float, bool, bool, dict[str, Any]]:
        """One control step towards target ``action`` = (u, v), sim units.

        Returns ``(obs, reward, terminated, truncated, info)``: terminated on
        success, truncated once ``max_episode_steps`` steps ran.
        """
        a = np.asarray(action, dtype=float).reshape(2)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        self.simulate(a)
        self.steps += 1
        info = self._info()
        truncated = self.steps >= self.config.max_episode_steps
        return self.observation(), info["reward"], info["success"], truncated, info

    # ---------------------------------------------------------------- rendering
    def render(self, size: int | None = None, action: ArrayLike | None = None) -> NDArray[np.uint8]:
        """RGB image (size, size, 3) uint8 of the workspace seen from above.

        +u points right and +v points **up** in the image (pixel row = (512 - v) * s),
        as on the table seen from above. Goals are drawn as light outlines of the
        block colours, blocks filled, the pusher grey, ``action`` (if given) as a cross.
        """
        return render_state(self.get_state(), size or self.config.render_size, action)


def _to_px(points: ArrayLike, size: int) -> NDArray[np.int32]:
    P = np.asarray(points, dtype=float).reshape(-1, 2)
    s = size / WORKSPACE_SIZE
    return np.stack([P[:, 0] * s, (WORKSPACE_SIZE - P[:, 1]) * s], axis=1).round().astype(np.int32)


def render_state(state: ArrayLike, size: int = 512, action: ArrayLike | None = None) -> NDArray[np.uint8]:
    """Render a state vector (8,) to an RGB uint8 image; see :meth:`PushLEnv.render`."""
    import cv2

    s = np.asarray(state, dtype=float).reshape(STATE_DIM)
    img = np.full((size, size, 3), TABLE_RGB, dtype=np.uint8)
    lw = max(1, size // 256)
    for a, b in WALLS:
        cv2.line(img, tuple(_to_px(a, size)[0]), tuple(_to_px(b, size)[0]), (90, 90, 90), 2 * lw)
    for name in BLOCK_NAMES:
        col = np.asarray(BLOCKS[name].color_rgb, dtype=float)
        light = tuple(int(c) for c in (0.45 * col + 0.55 * 255))
        cv2.fillPoly(img, [_to_px(outline_at(name, BLOCKS[name].goal), size)], light, cv2.LINE_AA)
    for j, name in enumerate(BLOCK_NAMES):
        poly = _to_px(outline_at(name, s[3 * j : 3 * j + 3]), size)
        cv2.fillPoly(img, [poly], BLOCKS[name].color_rgb, cv2.LINE_AA)
        cv2.polylines(img, [poly], True, (40, 40, 40), lw, cv2.LINE_AA)
    c = _to_px(s[6:8], size)[0]
    r = int(round(PUSHER_RADIUS * size / WORKSPACE_SIZE))
    cv2.circle(img, (int(c[0]), int(c[1])), r, (110, 110, 110), -1, cv2.LINE_AA)
    if action is not None:
        t = _to_px(action, size)[0]
        d = max(3, size // 100)
        cv2.line(img, (int(t[0]) - d, int(t[1])), (int(t[0]) + d, int(t[1])), (200, 30, 30), lw)
        cv2.line(img, (int(t[0]), int(t[1]) - d), (int(t[0]), int(t[1]) + d), (200, 30, 30), lw)
    return img


def write_video(frames: Sequence[NDArray[np.uint8]], path: str | os.PathLike, fps: float = 10.0) -> None:
    """Write RGB frames (H, W, 3) uint8 to an mp4 (OpenCV ``mp4v``), atomically."""
    import cv2

    from s2r.core.atomic import atomic_path
    from s2r.core.errors import S2RError

    if not frames:
        raise S2RError(f"no frames to write to {path}")
    h, w = frames[0].shape[:2]
    with atomic_path(path, suffix=".mp4") as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
        if not writer.isOpened():
            raise S2RError(f"OpenCV could not open a mp4v video writer for {path}")
        try:
            for f in frames:
                writer.write(cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2BGR))
        finally:
            writer.release()
