"""The Push-L task (SPEC section 3), without its simulator: walls, goals, scoring, the state
and observation layouts, the reset distribution and the pusher's PD law.

This module imports no physics engine: the real-table loop uses it alone. The pymunk
simulation is :mod:`policy.pushl.env`, its drawing and video writer :mod:`policy.pushl.render`.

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

Action: the absolute pusher target (u, v) in sim units. One control step
(:data:`CONTROL_HZ`) runs :data:`SIM_HZ` / :data:`CONTROL_HZ` substeps of
dt = 1 / :data:`SIM_HZ` s with the PD law of :func:`pd_velocity`
(``v += (100 (a - p) + 20 (0 - v)) dt``).

Scoring (our reading of SPEC section 3, see :func:`evaluate_poses`):
    overlap(j, i) = area(block j ∩ goal i) for the four (block, goal) pairs;
    overlap_i     = overlap(L0, i) + overlap(L1, i)   (goal i covered by either block,
                    so the blocks may swap goals);
    success       = overlap_0 + overlap_1 > 0.9 (area(goal 0) + area(goal 1));
    reward        = clip((overlap_0 / area(goal 0) + overlap_1 / area(goal 1)) / 1.8, 0, 1).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence, TypeVar

import numpy as np
import shapely.geometry as sg
from numpy.typing import ArrayLike, NDArray

from transforms.blocks import BLOCK_NAMES, BLOCKS, PUSHER_RADIUS, goal_rectangle_centre, keypoints_at, outline_at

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


#: Physics and control rates (Hz) and the pusher's PD gains (1/s^2, 1/s).
SIM_HZ = 100
CONTROL_HZ = 10
PUSHER_KP = 100.0
PUSHER_KV = 20.0

V = TypeVar("V", float, NDArray[np.float64])


def pd_velocity(p: V, v: V, target: V, k_p: float, k_v: float, dt: float) -> V:
    """The pusher's velocity after one substep of the PD law: ``v + (k_p (a - p) - k_v v) dt``.

    ``p``, ``v``, ``target``: one coordinate (float) or (u, v) arrays, sim units and
    units/s; ``k_p`` (1/s^2), ``k_v`` (1/s), ``dt`` (s). The position then moves by
    ``v dt`` (pymunk's integration; :class:`s2r.loop.pusher_model.PusherModel` does the same).
    """
    return v + (k_p * (target - p) - k_v * v) * dt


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



def independent_angles_state(seed: int) -> NDArray[np.float64]:
    """A start (8,) like :func:`reset_state`'s for ``seed`` > 50 but with each block at its own
    angle: not the SPEC's reset distribution (there both blocks share one angle), the one a
    person placing two blocks on a table gives.

    Positions and the agent as :func:`reset_state` (the same draws); L0's angle is the SPEC's
    (``RandomState(seed).randn() * 2 pi - pi``), L1's the next draw of that stream, scaled the
    same way (rad). Raises ValueError for seeds <= 50 (the wall starts have no free angle)."""
    seed = int(seed)
    if seed <= 50:
        raise ValueError(f"independent_angles_state: seed {seed} must be > 50 (seeds <= 50 start at a wall, one angle)")
    state = reset_state(seed)
    rs = np.random.RandomState(seed)
    rs.randn()  # L0's angle, as reset_state draws it
    state[5] = float(rs.randn() * 2 * np.pi - np.pi)
    return state


#: half-width (sim units) of the square about the goal rectangle's centre that
#: :func:`near_goal_state` draws both block origins from
NEAR_GOAL_HALF_WIDTH = 90.0
#: draws :func:`near_goal_state` tries before it gives up (never reached in practice: seeds
#: 0-299 take 2.3 draws on average)
NEAR_GOAL_TRIES = 1000


def near_goal_state(seed: int) -> NDArray[np.float64]:
    """A start (8,) with both blocks near the goal, each at its own angle: not the SPEC's reset
    distribution (which rarely puts both blocks by the goal, and then at one angle), the one
    of a person who sets the blocks down by the goal, each turned anyhow, e.g. a half turn from
    its slot, so they must be turned and exchanged within the goal's reach.

    From ``RandomState(seed)``, per draw in this order: the two block origins (u0, v0, u1, v1)
    uniform in the goal rectangle's centre +- :data:`NEAR_GOAL_HALF_WIDTH` sim units, the two
    angles uniform in [-pi, pi) rad, the pusher (u, v) uniform in [50, 450). A draw is kept when
    the blocks do not overlap, the pusher lies clear of both (more than its radius + 2 units
    from each outline) and the goal is not already filled; else the next draw. Raises
    ValueError for a negative seed or if :data:`NEAR_GOAL_TRIES` draws all fail."""
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"near_goal_state: seed {seed} must be >= 0")
    c = goal_rectangle_centre()
    rs = np.random.RandomState(seed)
    for _ in range(NEAR_GOAL_TRIES):
        pos = c + rs.uniform(-NEAR_GOAL_HALF_WIDTH, NEAR_GOAL_HALF_WIDTH, (2, 2))
        ang = rs.uniform(-np.pi, np.pi, 2)
        agent = rs.uniform(50.0, 450.0, 2)
        poses = np.column_stack([pos, ang])
        b0, b1 = (_polygon(n, pose) for n, pose in zip(BLOCK_NAMES, poses))
        pusher = sg.Point(*agent)
        if b0.intersects(b1) or min(b0.distance(pusher), b1.distance(pusher)) <= PUSHER_RADIUS + 2.0:
            continue
        if evaluate_poses(poses)["success"]:
            continue
        return np.concatenate([poses.reshape(-1), agent]).astype(float)
    raise ValueError(f"near_goal_state: no valid start in {NEAR_GOAL_TRIES} draws for seed {seed}")


#: where an episode of a seed starts: ``"seed"``, the SPEC reset (both blocks at one angle),
#: ``"independent-angles"`` (:func:`independent_angles_state`: each block at its own angle) or
#: ``"near-goal"`` (:func:`near_goal_state`: both blocks by the goal, each at its own angle)
STARTS = ("seed", "independent-angles", "near-goal")
#: the command lines' help for a ``--starts`` flag (one text for every command that has one)
STARTS_HELP = ("where each seed's episode starts: seed = the SPEC reset (both blocks at one angle; default), "
               "independent-angles = the same positions with each block at its own angle (seeds > 50), "
               f"near-goal = both block origins within +-{NEAR_GOAL_HALF_WIDTH:g} units (each coordinate) of the goal's "
               "centre, each block at its own angle")


def starts_problem(starts: str, first_seed: int) -> str | None:
    """Why episodes of seeds from ``first_seed`` up cannot start as ``starts`` says (a line
    naming the flag and what is expected), or None: ``starts`` must be one of :data:`STARTS`,
    and independent angles need seeds > 50 (the wall starts have one angle). Callers check
    it where the arguments enter, before any episode runs."""
    if starts not in STARTS:
        return f"--starts must be one of {', '.join(STARTS)}, got {starts!r}"
    if starts == "independent-angles" and first_seed <= 50:
        return (f"--starts independent-angles needs seeds > 50 (got {first_seed}: seeds <= 50 start the blocks "
                "at a wall, at one angle)")
    return None


def start_state(seed: int, starts: str = "seed") -> NDArray[np.float64]:
    """The initial state (8,) of seed ``seed``'s episode (sim units, rad; before the settling
    step): :func:`reset_state` for ``starts="seed"``, :func:`independent_angles_state` for
    ``"independent-angles"``, :func:`near_goal_state` for ``"near-goal"``. Raises ValueError
    for another ``starts`` (naming :data:`STARTS`) or, with independent angles, a seed <= 50."""
    if starts == "seed":
        return reset_state(seed)
    if starts == "independent-angles":
        return independent_angles_state(seed)
    if starts == "near-goal":
        return near_goal_state(seed)
    raise ValueError(f"starts must be one of {STARTS}, got {starts!r}")


def episode_start(seed: int, starts: str = "seed") -> dict[str, Any]:
    """The start of seed ``seed``'s episode as keyword arguments of ``run_episode``:
    ``{"seed": seed}`` for ``starts="seed"``, else ``{"init_state": start_state(seed, starts)}``
    (the errors of :func:`start_state`)."""
    if starts == "seed":
        return {"seed": int(seed)}
    return {"init_state": start_state(seed, starts)}


def summarize_episodes(episodes: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The seed's evaluation statistics (SPEC section 3) over per-episode summaries, each
    with ``success`` (bool), ``max_reward`` (float) and ``steps`` (int).

    Returns ``episodes`` (count), ``successes``, ``success_rate`` (fraction of episodes that
    end in success), ``mean_score`` (mean of the per-episode maximum reward), ``mean_steps``
    (all episodes) and ``mean_steps_success`` (successful ones; None without any).
    """
    ok = [e for e in episodes if e["success"]]
    n = len(episodes)
    return {
        "episodes": n,
        "successes": len(ok),
        "success_rate": len(ok) / max(1, n),
        "mean_score": float(np.mean([e["max_reward"] for e in episodes])) if n else 0.0,
        "mean_steps": float(np.mean([e["steps"] for e in episodes])) if n else 0.0,
        "mean_steps_success": float(np.mean([e["steps"] for e in ok])) if ok else None,
    }
