"""The Push-L simulation (SPEC section 3) on pymunk 7, without gym or pygame.

The task itself (walls, goals, scoring, the state and observation layouts, the reset
distribution, the pusher's PD law) is :mod:`policy.pushl.task`, which imports no physics
engine; this module adds the physics. Drawing and the mp4 writer are
:mod:`policy.pushl.render`. Frames, units and layouts: see :mod:`policy.pushl.task`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pymunk
from numpy.typing import ArrayLike, NDArray

from policy.pushl.render import render_state
from policy.pushl.task import (
    CONTROL_HZ,
    PUSHER_KP,
    PUSHER_KV,
    SIM_HZ,
    STATE_DIM,
    WALL_RADIUS,
    WALLS,
    evaluate_poses,
    observation_from_state,
    pd_velocity,
    reset_state,
)
from policy.pushl.task import ARENA_HI, ARENA_LO  # noqa: F401  (still imported from here by policy.pushl.expert)
from transforms.blocks import BLOCK_NAMES, BLOCKS, PUSHER_RADIUS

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

    sim_hz: int = SIM_HZ
    control_hz: int = CONTROL_HZ
    k_p: float = PUSHER_KP
    k_v: float = PUSHER_KV
    max_episode_steps: int = 500
    render_size: int = 512


def _chipmunk_lib():
    """pymunk's cffi binding of Chipmunk (private to pymunk; None where it moved)."""
    try:
        from pymunk._chipmunk import lib

        probe = pymunk.Space()
        body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        probe.add(body)
        lib.cpBodySetVelocity(body._body, (0.0, 0.0))
        lib.cpBodyGetPosition(body._body).x
        lib.cpSpaceStep(probe._space, 0.01)
        return lib
    except Exception:  # pragma: no cover - depends on pymunk's internals
        return None


_CP = _chipmunk_lib()

#: A saved body state: per block (u, v, theta, vu, vv, omega), then agent (u, v, vu, vv).
Snapshot = tuple[float, ...]


class PushLEnv:
    """Push-L in pymunk 7: two L blocks, one kinematic circular pusher, four walls.

    Gymnasium-style API without the gymnasium dependency:
    ``reset(seed) -> (obs, info)``, ``step(action) -> (obs, reward, terminated,
    truncated, info)``. ``terminated`` is success; ``truncated`` is the step
    limit (``config.max_episode_steps``). State and observation layouts:
    :mod:`policy.pushl.task`.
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
        """One physics substep through pymunk's public API (the reference path)."""
        a = self.agent
        if target is not None:
            k_p, k_v, dt = self.config.k_p, self.config.k_v, self.dt
            p, v = a.position, a.velocity
            a.velocity = (
                pd_velocity(p.x, v.x, target[0], k_p, k_v, dt),
                pd_velocity(p.y, v.y, target[1], k_p, k_v, dt),
            )
        self.space.step(self.dt)

    def simulate(self, action: ArrayLike) -> None:
        """Advance one control step (10 substeps) towards target ``action`` (u, v); no scoring.

        The fast path for planners; :meth:`step` adds scoring and bookkeeping. It calls
        Chipmunk through pymunk's own cffi binding (~12x faster than the public API, whose
        Python overhead dominates at this size) and computes bit for bit the same
        substeps as :meth:`_substep` (tests/test_pushl_env.py checks it); without that
        binding it falls back to :meth:`_substep`.
        """
        t = (float(action[0]), float(action[1]))
        if _CP is None:
            for _ in range(self.n_substeps):
                self._substep(t)
            return
        k_p, k_v, dt = self.config.k_p, self.config.k_v, self.dt
        body, space = self.agent._body, self.space._space
        get_p, get_v, set_v, step = _CP.cpBodyGetPosition, _CP.cpBodyGetVelocity, _CP.cpBodySetVelocity, _CP.cpSpaceStep
        for _ in range(self.n_substeps):
            p, v = get_p(body), get_v(body)
            set_v(body, (pd_velocity(p.x, v.x, t[0], k_p, k_v, dt), pd_velocity(p.y, v.y, t[1], k_p, k_v, dt)))
            step(space, dt)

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

    @classmethod
    def replayed(cls, init_state: ArrayLike, actions: ArrayLike, config: PushLConfig | None = None) -> "PushLEnv":
        """A new env in exactly the state an episode reached: ``reset(state=init_state)``,
        then ``actions`` (k, 2) simulated in order (``steps`` = k).

        Unlike :meth:`save` / :meth:`restore` (and ``copy.deepcopy``, which copies the
        pymunk space), replaying rebuilds pymunk's contact caches as well, so the copy
        continues bit for bit as the original would under the same actions (a restored
        snapshot drifted ~0.02 units over 20 pushing steps). Cost: one control step per
        action (~40 us each).
        """
        env = cls(config)
        env.reset(state=init_state)
        for a in np.asarray(actions, dtype=float).reshape(-1, 2):
            env.simulate(a)
        env.steps = len(np.asarray(actions).reshape(-1, 2))
        return env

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

