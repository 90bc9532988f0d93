"""A scripted Push-L expert: a phase planner over push primitives checked in the simulator.

Strategy (the same for every episode, so demonstrations are consistent):

1. **Plan choice** (once per episode). The goals tile a 120 x 90 rectangle in
   two ways: nominal, or both blocks turned by pi about the rectangle centre
   (the blocks swap goals). Both blocks start at the same angle, so their turns
   always sum to ~pi; the block that needs the *smaller* turn goes second (it
   is turned next to the placed block, where room is short). Among the four
   (tiling, order) plans the cheapest cost-to-go estimate wins.
2. **Phase 1:** push the first block to its target (the other block may be
   pushed out of the goal rectangle when it is in the way).
3. **Phase 2:** push the second block to a staging pose ``staging_distance``
   behind its slot along its own -y axis (both L's slide into the rectangle
   along their +y axis, into the other block's notch); when it is on the far
   side of the rectangle it first goes to a waypoint beside it.
4. **Phase 3:** push the second block in; any disturbance of the first block
   is penalised (``disturb_weight``) and the true goal coverage is credited
   (``coverage_weight``), so pushes that fill the goal count even when the
   notches jam; a push whose rollout ends in success gets ``success_bonus``
   (shorter is better). Disturbing the first block too much sends the plan
   back to phase 1.

In every phase, block depth into a wall is penalised (``wall_weight``): the
kinematic pusher can force a block through a wall, where it is lost. A block
that is stuck within ``escape_wall_dist`` of a wall is first drawn
``escape_distance`` towards the arena centre.

Primitives: a contact point on a block face plus either a straight push
(inward normal or tilted by +-0.4 rad, ``push_lengths``) or a turning push
that follows the contact point in the block frame (``track_steps``). Every
candidate is rolled out in a private simulation from the true current state,
including its approach: a visibility-graph path around both blocks at
``approach_speed`` units/step, or a straight run-in from the current contact
when that is free (chained pushes). The primitive (and length) with the best
decrease of the phase objective per control step is executed open loop; the
targets sent are exactly those simulated. If nothing improves, the planner
retries with pushes of both blocks and no pre-filter; next to the placed
block it then stages the second block further out (up to +90 units); else it
holds for 8 steps.

Units: sim units, radians, control steps. Block cost = centre-of-gravity
distance + ``angle_weight`` * |angle error|.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
import shapely
import shapely.geometry as sg
from numpy.typing import ArrayLike, NDArray

from policy.pushl.env import ARENA_HI, ARENA_LO, WALL_RADIUS, PushLEnv, Snapshot, evaluate_poses
from transforms.blocks import BLOCK_NAMES, BLOCKS, PUSHER_RADIUS, goal_rectangle_centre, outline_at

R = PUSHER_RADIUS
#: The walls' inner faces (sim units): centre lines at 5 and 506, radius 2 -> 7 and 504.
WALL_FACE_LO, WALL_FACE_HI = ARENA_LO + WALL_RADIUS, ARENA_HI - WALL_RADIUS
#: Interior of the walls available to the pusher centre (sim units).
AGENT_MIN, AGENT_MAX = WALL_FACE_LO + R + 2.0, WALL_FACE_HI - R - 2.0


def wrap(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def cog_world(name: str, pose: ArrayLike) -> NDArray[np.float64]:
    u, v, th = pose
    c, s = math.cos(th), math.sin(th)
    g = BLOCKS[name].cog
    return np.array([u + c * g[0] - s * g[1], v + s * g[0] + c * g[1]])


def pose_with_cog(name: str, cog: ArrayLike, theta: float) -> NDArray[np.float64]:
    """The pose (u, v, theta) of block ``name`` whose centre of gravity is at ``cog``
    (the inverse of :func:`cog_world` at a given angle)."""
    c, s = math.cos(theta), math.sin(theta)
    g = BLOCKS[name].cog
    return np.array([cog[0] - (c * g[0] - s * g[1]), cog[1] - (s * g[0] + c * g[1]), theta])


RECT_CENTRE = goal_rectangle_centre()
GOAL_RECT = sg.Polygon(
    np.vstack([outline_at(n, BLOCKS[n].goal) for n in BLOCK_NAMES])
).convex_hull


GOAL_RECT_BUF = GOAL_RECT.buffer(4.0, join_style="mitre")
#: Centre of the walls' interior (sim units): (255.5, 255.5).
ARENA_CENTRE = np.full(2, 0.5 * (WALL_FACE_LO + WALL_FACE_HI))


#: Block outline vertices may reach this far into the walls' inner faces (sim units)
#: before the expert's objective penalises it (blocks start pressed to walls on seeds <= 50).
WALL_SLACK = 1.0


def wall_excess(poses: NDArray[np.float64]) -> float:
    """Summed depth (sim units) by which the blocks' outline vertices pass the walls' inner
    faces, less :data:`WALL_SLACK`. The kinematic pusher can force a block through a wall;
    a block caught in it cannot be pushed back, so plans that do this are penalised."""
    total = 0.0
    lo, hi = WALL_FACE_LO + WALL_SLACK, WALL_FACE_HI - WALL_SLACK
    for j, n in enumerate(BLOCK_NAMES):
        V = outline_at(n, poses[j])
        total += float(np.clip(lo - V, 0.0, None).sum() + np.clip(V - hi, 0.0, None).sum())
    return total


def target_poses(swapped: bool) -> NDArray[np.float64]:
    """Target poses (2, 3) of L0, L1 for the nominal tiling or the swapped one."""
    T = np.array([BLOCKS[n].goal for n in BLOCK_NAMES], dtype=float)
    if swapped:
        # turn each goal by pi about the rectangle centre (about the cog-free origin)
        T[:, :2] = 2 * RECT_CENTRE - T[:, :2]
        T[:, 2] += math.pi
    return T


@dataclass(frozen=True)
class ExpertConfig:
    """Tuning of the expert (sim units, control steps, radians)."""

    push_speed: float = 15.0
    approach_speed: float = 26.0
    settle_steps: int = 1
    standoff: float = 22.0  # run-in distance before contact along the push line
    clearance: float = R + 14.0  # waypoint offset from the blocks' convex hulls
    hard_margin: float = R + 2.0  # approach legs keep at least this from the blocks
    push_lengths: tuple[float, ...] = (4.0, 10.0, 24.0, 48.0, 80.0)
    tilts: tuple[float, ...] = (0.0, 0.4, -0.4)
    angle_weight: float = 150.0
    staging_distance: float = 45.0
    place_pos_tol: float = 3.5
    place_ang_tol: float = 0.04
    verify_top: int = 5
    disturb_weight: float = 3.0
    track_steps: tuple[int, ...] = (3, 6, 10, 16, 24)
    track_lead: float = 25.0
    stage_lat_tol: float = 5.0
    stage_ang_tol: float = 0.08
    detour_behind: float = 40.0  # the second block counts as behind the slot beyond this (along the insertion axis)
    detour_side: float = 150.0  # lateral offset of the detour waypoint from the rectangle centre
    wall_weight: float = 20.0  # objective penalty per unit of block depth into a wall
    success_bonus: float = 100.0  # added to the rate of a rollout that ends in success
    coverage_weight: float = 500.0  # phase-3 objective credit per unit of summed goal coverage
    restage_step: float = 30.0  # extra staging distance after each failed insertion
    escape_wall_dist: float = 25.0  # a stuck block this close to a wall is first drawn off it
    escape_distance: float = 70.0  # ... this far towards the arena centre (cog, sim units)
    escape_done: float = 15.0  # the escape ends within this of its point
    escape_primitives: int = 3  # ... or after this many pushes


@dataclass
class Candidate:
    block: int
    contact: NDArray[np.float64]
    direction: NDArray[np.float64]  # unit push direction
    normal: NDArray[np.float64]  # outward face normal
    length: float = 0.0
    cost_after: float = math.inf
    steps: float = 1.0
    chained: bool = False
    track: bool = False  # follow the contact point in the block frame while it turns
    local_contact: NDArray[np.float64] | None = None
    local_normal: NDArray[np.float64] | None = None


class ExpertPolicy:
    """Scripted expert implementing :class:`policy.pushl.evaluate.Policy`.

    ``act(obs, env)`` reads the env's body states (no stepping) and returns one
    pusher target (u, v) per call; it re-plans when its queue of targets runs out.
    """

    def __init__(self, config: ExpertConfig | None = None) -> None:
        self.cfg = config or ExpertConfig()
        self.sim = PushLEnv()
        self.debug = False
        self.log: list = []
        self.reset()

    def reset(self) -> None:
        self.queue: list[NDArray[np.float64]] = []
        self.plan: tuple[bool, int] | None = None  # (swapped, first block)
        self.phase = 1
        self.primitives = 0
        self.stuck = 0
        self.relaxed = False
        self.s_goal = np.zeros(3)
        self.extra_stage = 0.0
        self.last_push: Candidate | None = None
        #: (block, cog goal (2,), primitives left) while a block is drawn off a wall
        self.escape: tuple[int, NDArray[np.float64], int] | None = None
        #: geometry of the state being planned from (see _approach_geometry); a pure cache
        self._geo: dict | None = None

    # ------------------------------------------------------------------ costs
    def _cost(self, j: int, pose: ArrayLike, target: ArrayLike) -> float:
        name = BLOCK_NAMES[j]
        d = np.linalg.norm(cog_world(name, pose) - cog_world(name, target))
        return float(d + self.cfg.angle_weight * abs(wrap(pose[2] - target[2])))

    @staticmethod
    def _wall_distance(j: int, poses: NDArray[np.float64]) -> float:
        """Smallest distance (sim units) of block j's outline vertices to a wall's inner face."""
        V = outline_at(BLOCK_NAMES[j], poses[j])
        return float(min((V - WALL_FACE_LO).min(), (WALL_FACE_HI - V).min()))

    def _staging(self, s: int, T: NDArray[np.float64]) -> NDArray[np.float64]:
        th = T[s, 2]
        st = T[s].copy()
        d = self.cfg.staging_distance + self.extra_stage
        st[0] += d * math.sin(th)
        st[1] -= d * math.cos(th)
        return st

    def _choose_plan(self, poses: NDArray[np.float64]) -> tuple[bool, int]:
        best, best_c = (False, 0), math.inf
        for swapped in (False, True):
            T = target_poses(swapped)
            for f in (0, 1):
                s = 1 - f
                # the second block is turned next to the placed first one, where turning is
                # cramped: give it the smaller of the two turns (they always sum to ~pi)
                c = self._cost(f, poses[f], T[f]) + self._cost(s, poses[s], self._staging(s, T))
                c += 2 * self.cfg.angle_weight * abs(wrap(poses[s, 2] - T[s, 2]))
                if c < best_c:
                    best, best_c = (swapped, f), c
        return best

    def _objective(self, poses: NDArray[np.float64], score: dict | None = None) -> float:
        """Phase objective + wall penalty; ``score``: :func:`evaluate_poses` of ``poses``
        when the caller already has it."""
        return self._phase_objective(poses, score) + self.cfg.wall_weight * wall_excess(poses)

    def _phase_objective(self, poses: NDArray[np.float64], score: dict | None = None) -> float:
        swapped, f = self.plan  # type: ignore[misc]
        s = 1 - f
        T = target_poses(swapped)
        cf = self._cost(f, poses[f], T[f])
        if self.escape is not None:
            # drawing a block off a wall: its cog distance to the escape point (plus, when
            # the first block is already placed, the penalty for disturbing it)
            j, goal, _ = self.escape
            d = float(np.linalg.norm(cog_world(BLOCK_NAMES[j], poses[j]) - goal))
            return d + (self.cfg.disturb_weight * cf if self.phase > 1 else 0.0)
        if self.phase == 1:
            blocker = sg.Polygon(outline_at(BLOCK_NAMES[s], poses[s])).intersection(GOAL_RECT).area
            return cf + 0.05 * blocker
        w = self.cfg.disturb_weight
        if self.phase == 2:
            intr = sg.Polygon(outline_at(BLOCK_NAMES[s], poses[s])).intersection(GOAL_RECT_BUF).area
            return self._cost(s, poses[s], self.s_goal) + w * cf + 0.1 * intr
        J = self._cost(s, poses[s], T[s]) + w * cf
        if self.cfg.coverage_weight:
            # inserting: also reward the true goal coverage, so a push that fills the goal
            # counts even when the pose error is stuck (the blocks' notches jam)
            J -= self.cfg.coverage_weight * (score or evaluate_poses(poses))["coverage"]
        return J

    def _detour(self, s: int, poses: NDArray[np.float64], st: NDArray[np.float64]) -> NDArray[np.float64]:
        """The staging pose, or a waypoint beside the goal rectangle when the second block
        is on the far side of it (so it goes around the placed block, not through it)."""
        rel, axis, perp = self._insertion_frame(s, poses, st)
        if rel @ axis < -self.cfg.detour_behind:
            return st
        return self._detour_waypoint(s, st, 1.0 if rel @ perp >= 0 else -1.0)

    def _insertion_frame(self, s: int, poses: NDArray[np.float64], st: NDArray[np.float64]):
        """(second block's cog relative to the goal rectangle centre, insertion axis of
        staging pose ``st``, the axis turned by -pi/2), sim units."""
        th = st[2]
        axis = np.array([-math.sin(th), math.cos(th)])  # insertion direction
        perp = np.array([axis[1], -axis[0]])
        return cog_world(BLOCK_NAMES[s], poses[s]) - RECT_CENTRE, axis, perp

    def _detour_waypoint(self, s: int, st: NDArray[np.float64], side: float) -> NDArray[np.float64]:
        """The detour waypoint pose beside the goal rectangle on ``side`` (+1 / -1 along perp)."""
        th = st[2]
        axis = np.array([-math.sin(th), math.cos(th)])
        perp = np.array([axis[1], -axis[0]])
        cog_t = RECT_CENTRE - axis * (self.cfg.detour_behind + 25.0) + perp * side * self.cfg.detour_side
        return pose_with_cog(BLOCK_NAMES[s], np.clip(cog_t, 80.0, 432.0), th)

    def _update_phase(self, poses: NDArray[np.float64]) -> None:
        swapped, f = self.plan  # type: ignore[misc]
        s = 1 - f
        T = target_poses(swapped)
        name_f = BLOCK_NAMES[f]
        ef = np.linalg.norm(cog_world(name_f, poses[f]) - cog_world(name_f, T[f]))
        af = abs(wrap(poses[f, 2] - T[f, 2]))
        placed = ef < self.cfg.place_pos_tol and af < self.cfg.place_ang_tol
        if self.phase == 1 and placed:
            self.phase = 2
        elif self.phase > 1 and (ef > 3 * self.cfg.place_pos_tol or af > 3 * self.cfg.place_ang_tol):
            self.phase = 1
        if self.phase == 2:
            st = self._staging(s, T)
            self.s_goal = self._detour(s, poses, st)
            th = T[s, 2]
            axis = np.array([-math.sin(th), math.cos(th)])  # insertion direction
            d = cog_world(BLOCK_NAMES[s], poses[s]) - cog_world(BLOCK_NAMES[s], st)
            lat = abs(d @ np.array([axis[1], -axis[0]]))
            along = d @ axis
            if lat < self.cfg.stage_lat_tol and abs(wrap(poses[s, 2] - th)) < self.cfg.stage_ang_tol and -25.0 < along < 30.0:
                self.phase = 3
                self.extra_stage = 0.0

    # ------------------------------------------------------------- candidates
    def _contacts(self, j: int, poses: NDArray[np.float64], obstacles: list[sg.Polygon]) -> list[Candidate]:
        name = BLOCK_NAMES[j]
        V = outline_at(name, poses[j])
        out: list[Candidate] = []
        for k in range(len(V)):
            a, b = V[k], V[(k + 1) % len(V)]
            e = b - a
            ln = float(np.linalg.norm(e))
            t_hat = e / ln
            n = np.array([t_hat[1], -t_hat[0]])  # outward for CCW outlines
            n_pts = 1 if ln <= 35 else (3 if ln <= 65 else 5)
            for s in np.linspace(5.0, ln - 5.0, n_pts) if n_pts > 1 else [ln * 0.5]:
                c = a + t_hat * s
                centre = c + n * (R + 0.5)
                if not (AGENT_MIN <= centre[0] <= AGENT_MAX and AGENT_MIN <= centre[1] <= AGENT_MAX):
                    continue
                pt = sg.Point(centre)
                if any(o.distance(pt) < R - 0.01 for o in obstacles):
                    continue
                for tilt in self.cfg.tilts:
                    if tilt != 0.0 and ln < 60:
                        continue
                    ct, st = math.cos(tilt), math.sin(tilt)
                    d = -n * ct + t_hat * st
                    out.append(Candidate(j, c, d / np.linalg.norm(d), n))
                if self.cfg.track_steps and ln >= 60 and (s < 0.3 * ln or s > 0.7 * ln):
                    # turning push at a long face's end, following the block as it turns
                    th = poses[j, 2]
                    cs, sn = math.cos(-th), math.sin(-th)
                    rel = c - poses[j, :2]
                    lc = np.array([cs * rel[0] - sn * rel[1], sn * rel[0] + cs * rel[1]])
                    ln_ = np.array([cs * n[0] - sn * n[1], sn * n[0] + cs * n[1]])
                    out.append(Candidate(j, c, -n, n, track=True, local_contact=lc, local_normal=ln_))
        return out

    def _line_targets(self, start: NDArray[np.float64], end: NDArray[np.float64], speed: float) -> list:
        dist = float(np.linalg.norm(end - start))
        k = max(1, int(math.ceil(dist / speed)))
        return [start + (end - start) * (i / k) for i in range(1, k + 1)]

    def _push_targets(self, cand: Candidate, length: float, start: NDArray[np.float64] | None) -> list:
        """Run-in from ``start`` (default: the pre-contact point) to contact, then the push."""
        centre = cand.contact + cand.normal * (R + 0.5)
        pre = centre - cand.direction * self.cfg.standoff if start is None else start
        end = centre + cand.direction * length
        pts = [pre] + self._line_targets(pre, centre, self.cfg.push_speed)
        pts += self._line_targets(centre, end, self.cfg.push_speed)
        pts += [end] * self.cfg.settle_steps
        return pts

    def _rollout(self, snap: Snapshot, agent0: NDArray[np.float64], targets: list) -> NDArray[np.float64]:
        s = list(snap)
        s[12:16] = [float(agent0[0]), float(agent0[1]), 0.0, 0.0]
        self.sim.restore(tuple(s), fresh=True)
        for t in targets:
            self.sim.simulate(t)
        return self.sim.block_poses()

    def _predicted_gain(self, cand: Candidate, poses: NDArray[np.float64], target: NDArray[np.float64]) -> float:
        """First-order cost change per unit push (negative = improves), frictionless quasi-static model."""
        j = cand.block
        name = BLOCK_NAMES[j]
        g = cog_world(name, poses[j])
        I = self.sim.blocks[j].moment
        r = cand.contact - g
        n_in = -cand.normal
        b = r[0] * n_in[1] - r[1] * n_in[0]
        k = 1.0 / (1.0 + b * b / I)
        dg = n_in * k
        dth = b * k / I
        e = g - cog_world(name, target)
        de = float(e @ dg) / max(1e-6, float(np.linalg.norm(e)))
        ea = wrap(poses[j, 2] - target[2])
        return de + self.cfg.angle_weight * math.copysign(1.0, ea) * dth * (1.0 if abs(ea) > 1e-3 else 0.0)

    # --------------------------------------------------------------- approach
    def _approach_geometry(self, start: NDArray[np.float64], poses: NDArray[np.float64]) -> dict:
        """The obstacles and visibility-graph nodes of one state (block poses + pusher start),
        built once and shared by every candidate of a planning call (pure: the same inputs
        give the same geometry)."""
        key = (poses.tobytes(), np.asarray(start, dtype=float).tobytes())
        if self._geo is not None and self._geo["key"] == key:
            return self._geo
        hard = [sg.Polygon(outline_at(n, poses[j])).buffer(self.cfg.hard_margin) for j, n in enumerate(BLOCK_NAMES)]
        hard_u = shapely.union_all(hard)
        shapely.prepare(hard_u)
        p0 = sg.Point(start)
        # the pusher may start inside a buffer (spawned on a block): ignore those for the first leg
        hard_s = []
        for j, h in enumerate(hard):
            if h.contains(p0):
                h = sg.Polygon(outline_at(BLOCK_NAMES[j], poses[j])).buffer(R - 1.5)
                if h.contains(p0):
                    continue
            hard_s.append(h)
        hard_su = shapely.union_all(hard_s) if hard_s else sg.Polygon()
        hulls: list[NDArray[np.float64]] = []
        for j, n in enumerate(BLOCK_NAMES):
            hull = sg.Polygon(outline_at(n, poses[j])).convex_hull.buffer(self.cfg.clearance, join_style="mitre")
            for p in np.asarray(hull.exterior.coords)[:-1]:
                p = np.clip(p, AGENT_MIN, AGENT_MAX)
                if not hard_u.contains(sg.Point(p)):
                    hulls.append(p)
        run_in_hard = [sg.Polygon(outline_at(n, poses[j])).buffer(R - 1.0) for j, n in enumerate(BLOCK_NAMES)]
        self._geo = {"key": key, "hard_u": hard_u, "hard_su": hard_su, "hulls": hulls,
                     "free": {}, "run_in_hard": run_in_hard}
        return self._geo

    def _approach_path(
        self, start: NDArray[np.float64], goal: NDArray[np.float64], poses: NDArray[np.float64]
    ) -> list[NDArray[np.float64]] | None:
        """Shortest polyline start -> goal keeping ``hard_margin`` off both blocks (visibility graph)."""
        geo = self._approach_geometry(start, poses)
        hard_u, hard_su, pair_free = geo["hard_u"], geo["hard_su"], geo["free"]

        def free(i: int, k: int) -> bool:
            if i >= 2 and k >= 2:  # hull node to hull node: the same for every goal
                key = (i, k) if i < k else (k, i)
                if key not in pair_free:
                    pair_free[key] = not hard_u.intersects(sg.LineString([nodes[i], nodes[k]]))
                return pair_free[key]
            return not (hard_su if i == 0 else hard_u).intersects(sg.LineString([nodes[i], nodes[k]]))

        nodes = [start, goal] + geo["hulls"]
        if free(0, 1):
            return [start, goal]
        N = len(nodes)
        dist = [math.inf] * N
        prev = [-1] * N
        dist[0] = 0.0
        heap = [(0.0, 0)]
        while heap:
            d, i = heapq.heappop(heap)
            if d > dist[i]:
                continue
            if i == 1:
                break
            for k in range(1, N):
                if k == i:
                    continue
                nd = d + float(np.linalg.norm(nodes[k] - nodes[i]))
                if nd < dist[k] and free(i, k):
                    dist[k], prev[k] = nd, i
                    heapq.heappush(heap, (nd, k))
        if not math.isfinite(dist[1]):
            return None
        path, i = [], 1
        while i != -1:
            path.append(nodes[i])
            i = prev[i]
        return path[::-1]

    def _approach_targets(self, path: list[NDArray[np.float64]]) -> list:
        out: list = []
        for p, q in zip(path[:-1], path[1:]):
            out += self._line_targets(p, q, self.cfg.approach_speed)
        return out

    # ------------------------------------------------------------------- plan
    def _plan(self, env: PushLEnv) -> list[NDArray[np.float64]]:
        snap = env.save()
        poses = env.block_poses()
        agent = env.agent_pos
        if self.plan is None:
            self.plan = self._choose_plan(poses)
        self._update_phase(poses)
        swapped, f = self.plan
        s = 1 - f
        if self.escape is not None:
            j, goal, left = self.escape
            if left <= 0 or np.linalg.norm(cog_world(BLOCK_NAMES[j], poses[j]) - goal) < self.cfg.escape_done:
                self.escape = None
        J0 = self._objective(poses)
        obstacles = [sg.Polygon(outline_at(n, poses[j])) for j, n in enumerate(BLOCK_NAMES)]
        cands = self._candidate_pushes(poses, obstacles)
        best, best_rate, best_targets = None, 1e-3, None
        for c in cands:
            run_in = self._run_in(c, agent, poses)
            if run_in is None:
                continue
            res = self._rollout_lengths(snap, c, run_in, J0)
            if res is not None and res[0] > best_rate:
                best_rate, best_targets, best = res[0], res[1], c
        if best_targets is None:
            # nothing improves the phase objective: hold briefly, then try both blocks
            # (all pushes of both blocks, no first-order pre-filter)
            self.stuck += 1
            if not self.relaxed:
                self.relaxed = True
                return self._plan(env)
            self.relaxed = False
            active = f if self.phase == 1 else s
            if self.escape is None and self._wall_distance(active, poses) < self.cfg.escape_wall_dist:
                # stuck against a wall: first draw the block towards the arena centre
                g = cog_world(BLOCK_NAMES[active], poses[active])
                to_c = ARENA_CENTRE - g
                goal = g + to_c / max(float(np.linalg.norm(to_c)), 1e-6) * self.cfg.escape_distance
                self.escape = (active, goal, self.cfg.escape_primitives)
                return self._plan(env)
            if self.escape is not None:
                self.escape = None
                return [agent.copy()] * 8
            if self.phase >= 2:
                # a local minimum next to the placed block: stage further out and retry
                self.extra_stage = min(self.extra_stage + self.cfg.restage_step, 3 * self.cfg.restage_step)
                self.phase = 2
                self.s_goal = self._detour(s, poses, self._staging(s, target_poses(swapped)))
                return self._plan(env) if self.stuck % 3 else [agent.copy()] * 8
            return [agent.copy()] * 8
        self.relaxed = False
        self.primitives += 1
        self.last_push = best
        if self.escape is not None:
            self.escape = (self.escape[0], self.escape[1], self.escape[2] - 1)
        if self.debug:
            self.log.append((env.steps, self.phase, round(J0, 1), len(best_targets), round(best_rate, 2), len(cands)))
        return best_targets

    def _candidate_pushes(self, poses: NDArray[np.float64], obstacles: list, extra=None) -> list[Candidate]:
        """The pushes to roll out for the current plan, phase and mode: of the active block
        (both when relaxed; the escaping block; in phase 1 also the other block when it lies
        in the goal rectangle), pre-filtered by the first-order gain unless relaxed or
        escaping. ``extra(j)``: more candidates for block j, put first and never filtered
        (chained pushes)."""
        swapped, f = self.plan  # type: ignore[misc]
        s = 1 - f
        if self.escape is not None:
            blocks = [self.escape[0]]
        elif self.relaxed:
            blocks = [f, s]
        else:
            blocks = [f] if self.phase == 1 else [s]
            # the other block may be pushed out of the goal rectangle
            if self.phase == 1 and obstacles[s].intersection(GOAL_RECT.buffer(10.0)).area > 1.0:
                blocks.append(s)
        T = target_poses(swapped)
        tgt = {f: T[f], s: (self.s_goal if self.phase == 2 else T[s])}
        cands: list[Candidate] = []
        for j in blocks:
            cs = (extra(j) if extra is not None else []) + self._contacts(j, poses, obstacles)
            if (self.phase > 1 or j == f) and not self.relaxed and self.escape is None:
                cs = [c for c in cs if c.chained or self._predicted_gain(c, poses, tgt[j]) < 0.0]
            cands += cs
        return cands

    def _run_in(self, c: Candidate, agent: NDArray[np.float64], poses) -> list | None:
        """Targets from the pusher's position to the contact centre (approach path + run-in)."""
        centre = c.contact + c.normal * (R + 0.5)
        pre = centre - c.direction * self.cfg.standoff
        # chain: run in straight from where the pusher is when that is collision-free
        hard = self._approach_geometry(agent, poses)["run_in_hard"]
        seg = sg.LineString([agent, centre])
        if np.linalg.norm(agent - centre) < 2 * self.cfg.standoff and not any(h.intersects(seg) for h in hard):
            return self._line_targets(agent, centre, self.cfg.push_speed)
        path = self._approach_path(agent, pre, poses)
        if path is None:
            return None
        return self._approach_targets(path) + self._line_targets(pre, centre, self.cfg.push_speed)

    def _rollout_lengths(
        self, snap: Snapshot, c: Candidate, run_in: list, J0: float,
        origin: NDArray[np.float64] | None = None,
    ):
        """Simulate run-in + push from the true state, branching at each push length.

        ``origin``: where a straight push's lengths are counted from (default: the
        contact centre, the pusher centre touching the contact point).
        Returns (best rate, targets) or None."""
        cfg = self.cfg
        sim = self.sim
        sim.restore(snap, fresh=True)
        for t in run_in:
            sim.simulate(t)
        centre = c.contact + c.normal * (R + 0.5) if origin is None else origin
        targets = list(run_in)
        best = None
        if c.track:
            j = c.block
            k = 0
            for K in cfg.track_steps:
                while k < K:
                    u, v, th = sim.block_poses()[j]
                    cs, sn = math.cos(th), math.sin(th)
                    lc, nl = c.local_contact, c.local_normal
                    cw = np.array([u + cs * lc[0] - sn * lc[1], v + sn * lc[0] + cs * lc[1]])
                    nw = np.array([cs * nl[0] - sn * nl[1], sn * nl[0] + cs * nl[1]])
                    t = cw + nw * (R + 0.5 - cfg.track_lead)
                    sim.simulate(t)
                    targets.append(t)
                    k += 1
                best = self._score_branch(targets, targets[-1], J0, best)
            return best
        done = 0.0
        for L in cfg.push_lengths:
            seg = self._line_targets(centre + c.direction * done, centre + c.direction * L, cfg.push_speed)
            for t in seg:
                sim.simulate(t)
            targets += seg
            done = L
            best = self._score_branch(targets, centre + c.direction * L, J0, best)
        return best

    def _score_branch(self, targets: list, end: NDArray[np.float64], J0: float, best):
        """Let the planning sim settle at ``end``, score the rate of progress of
        ``targets`` + settling, restore the sim, and return the better of that and ``best``."""
        cfg, sim = self.cfg, self.sim
        branch = sim.save()
        for _ in range(cfg.settle_steps):
            sim.simulate(end)
        poses = sim.block_poses()
        score = evaluate_poses(poses) if self.phase >= 2 else None  # one evaluation for both uses
        J = self._objective(poses, score)
        rate = (J0 - J) / (len(targets) + cfg.settle_steps + 3.0)
        if score is not None and score["success"]:
            # finishing: any push that ends the episode beats progress on the pose objective,
            # the shorter the better
            rate += cfg.success_bonus / (len(targets) + cfg.settle_steps)
        if best is None or rate > best[0]:
            best = (rate, list(targets) + [end] * cfg.settle_steps)
        sim.restore(branch)
        return best

    def act(self, obs: NDArray[np.float64], env: PushLEnv) -> NDArray[np.float64]:
        if not self.queue:
            self.queue = list(self._plan(env))
        t = np.clip(self.queue.pop(0), AGENT_MIN - 5, AGENT_MAX + 5)
        return np.asarray(t, dtype=float)
