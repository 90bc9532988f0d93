"""A state-consistent Push-L expert: every decision is a function of the simulator state.

:class:`policy.pushl.expert.ExpertPolicy` keeps memory across primitives (the plan chosen
at the episode's start, a phase with hysteresis, re-staging and escape counters, the
queue of a primitive in progress). A policy that sees only states cannot imitate that.
:class:`StateExpert` reuses its primitives, rollouts and objectives but derives, at every
planning call, from the current state alone (block poses, pusher position **and
velocity**; deterministic tie-breaks):

* **plan** (tiling + order): the "near" rule ``near_weight * cost(first -> goal) +
  cost(second -> staging)``, which does not flip as the first block turns;
* **phase**: 1 until the first block is within the placing tolerance; 3 while the second
  block lies in a corridor from its staging pose to its slot that widens towards the
  slot (or the goal coverage exceeds ``insert_coverage``), where the first block may be
  off by ``insert_slack`` times the tolerance; else 2 (with ``place_slack`` > 1: 2 while
  the first block is within ``place_slack`` times the tolerance, unless the pusher touches
  it, so a placing push goes on while it improves and the block is not left just inside
  the threshold; default 1, the shipped rule);
* **continuation**: when the pusher touches a block, pushes from the current contact
  start at once, from the point the pusher is already tracking (its position plus the PD
  lag of its velocity), and the candidate that continues the current motion gets a
  bonus ``continue_bonus``: a push in progress goes on because it is still the best
  choice from the new state;
* **recovery** within one call: the next phase down (a loosely placed first block: go
  on to staging; a stuck insertion: align again), draw a block stuck at a wall towards
  the arena centre, else back the pusher off the blocks (never a
  hold, which would leave the state, and so the next plan, unchanged).

``act`` executes at most ``replan_every`` targets of a plan before planning again from
the state (``None``: the whole primitive); the plan itself never depends on what came
before. Units: sim units, radians, control steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely.geometry as sg
from numpy.typing import NDArray

from policy.pushl.env import PushLConfig, PushLEnv
from policy.pushl.task import evaluate_poses, pd_velocity
from policy.pushl.expert import (
    AGENT_MAX,
    AGENT_MIN,
    ARENA_CENTRE,
    GOAL_RECT,
    GOAL_RECT_BUF,
    R,
    Candidate,
    ExpertConfig,
    ExpertPolicy,
    cog_world,
    target_poses,
    wrap,
)
from transforms.blocks import BLOCK_NAMES, outline_at


def pd_lag_seconds(config: PushLConfig | None = None) -> float:
    """Steady-state lag (s) of the pusher's PD law: while it follows targets that advance
    by the same step every control step, the last target sent lies ``lag * velocity``
    ahead of the pusher centre (0.16 s with the SPEC gains at 100 / 10 Hz). The same
    semi-implicit Euler substeps as :meth:`PushLEnv.simulate`, on a unit ramp."""
    cfg = config or PushLConfig()
    dt, n = 1.0 / cfg.sim_hz, cfg.sim_hz // cfg.control_hz
    p = v = x = 0.0
    for _ in range(400):
        x += 1.0
        for _ in range(n):
            v = pd_velocity(p, v, x, cfg.k_p, cfg.k_v, dt)
            p += v * dt
    return (x - p) / v


#: :func:`pd_lag_seconds` of the simulation's PD law (s).
PD_LAG_S = pd_lag_seconds()


@dataclass(frozen=True)
class StateExpertConfig(ExpertConfig):
    """:class:`ExpertConfig` plus the state rules (sim units, radians, control steps)."""

    near_weight: float = 2.0  # plan cost: near_weight * cost(first) + cost(second -> staging)
    insert_slack: float = 3.0  # first-block tolerance factor while the second is inserting
    insert_coverage: float = 0.8  # phase 3 above this summed goal coverage
    corridor_lat: tuple[float, float] = (5.0, 15.0)  # lateral tolerance at staging, at slot
    corridor_ang: tuple[float, float] = (0.08, 0.25)  # angle tolerance at staging, at slot
    contact_gap: float = 2.0  # the pusher touches a block within this of R (sim units)
    continue_bonus: float = 1.5  # rate factor of the push that continues the current motion
    continue_cos: float = 0.9  # ... whose first direction is within acos(this) of the velocity
    min_speed: float = 20.0  # pusher speed (units/s) below which there is no current motion
    stage_range: float = 90.0  # the staging pose may lie this much further out (sim units)
    restage_steps: tuple[float, ...] = (30.0, 60.0, 90.0)  # fall-back minimum staging distances (+)
    backoff: float = 30.0  # recovery step away from the blocks (sim units)
    replan_every: int | None = 4  # act: re-plan from the state after this many targets
    place_slack: float = 1.0  # phase 2 accepts the first block within this x the placing tolerance
    # (> 1: unless the pusher touches it, when phase 1 refines it on while a push improves it)


class StateExpert(ExpertPolicy):
    """Scripted expert whose every plan is a function of the simulator state.

    Implements :class:`policy.pushl.evaluate.Policy`. ``plan_from(env)`` is the pure
    part (the same state gives the same targets, whatever came before); ``act`` only
    buffers up to ``replan_every`` of them.
    """

    def __init__(self, config: StateExpertConfig | None = None) -> None:
        super().__init__(config or StateExpertConfig())
        self.cfg: StateExpertConfig

    def reset(self) -> None:
        super().reset()
        self.pending: list[NDArray[np.float64]] = []
        self.refining = False
        self._restage = 0.0  # extra minimum staging distance of the current fall-back (one call)

    # ------------------------------------------------------------ state rules
    def choose_plan(self, poses: NDArray[np.float64]) -> tuple[bool, int]:
        """(swapped, first block) by the near rule; ties go to the earlier of
        (nominal, L0 first), (nominal, L1), (swapped, L0), (swapped, L1)."""
        best, best_c = (False, 0), math.inf
        for swapped in (False, True):
            T = target_poses(swapped)
            for f in (0, 1):
                s = 1 - f
                c = self.cfg.near_weight * self._cost(f, poses[f], T[f])
                c += self._cost(s, poses[s], self._staging_at(s, T, 0.0))
                if c < best_c - 1e-9:
                    best, best_c = (swapped, f), c
        return best

    def _staging_at(self, s: int, T: NDArray[np.float64], extra: float) -> NDArray[np.float64]:
        th = T[s, 2]
        st = T[s].copy()
        d = self.cfg.staging_distance + extra
        st[0] += d * math.sin(th)
        st[1] -= d * math.cos(th)
        return st

    def first_block_error(self, poses: NDArray[np.float64], plan: tuple[bool, int]) -> tuple[float, float]:
        """(centre-of-gravity distance (sim units), absolute angle error (rad)) of the first
        block of ``plan`` from its goal pose."""
        swapped, f = plan
        T = target_poses(swapped)
        nf = BLOCK_NAMES[f]
        ef = float(np.linalg.norm(cog_world(nf, poses[f]) - cog_world(nf, T[f])))
        return ef, abs(wrap(poses[f, 2] - T[f, 2]))

    def _first_placed(self, poses: NDArray[np.float64], plan: tuple[bool, int], slack: float) -> bool:
        """Is the first block within ``slack`` times the placing tolerance of its goal?"""
        ef, af = self.first_block_error(poses, plan)
        return ef < slack * self.cfg.place_pos_tol and af < slack * self.cfg.place_ang_tol

    def phase_from(self, poses: NDArray[np.float64], plan: tuple[bool, int], touching_first: bool = False) -> int:
        """The phase (1, 2 or 3) of ``poses`` under ``plan`` (see the module doc).
        ``touching_first``: the pusher touches the first block (with ``place_slack`` > 1 a
        placing push in progress goes on, whatever the tolerance, while it improves)."""
        cfg = self.cfg
        swapped, f = plan
        s = 1 - f
        T = target_poses(swapped)
        if not self._first_placed(poses, plan, cfg.insert_slack):
            return 1
        inserting = self._in_corridor(s, poses, T) or evaluate_poses(poses)["coverage"] > cfg.insert_coverage
        if inserting:
            return 3
        if cfg.place_slack > 1.0:
            if touching_first:
                return 1
            return 2 if self._first_placed(poses, plan, cfg.place_slack) else 1
        return 2 if self._first_placed(poses, plan, 1.0) else 1

    def _in_corridor(self, s: int, poses: NDArray[np.float64], T: NDArray[np.float64]) -> bool:
        """Does the second block lie between its staging pose and its slot, within a
        lateral / angular tolerance that widens towards the slot?"""
        cfg = self.cfg
        th = T[s, 2]
        axis = np.array([-math.sin(th), math.cos(th)])  # insertion direction
        name = BLOCK_NAMES[s]
        d = cog_world(name, poses[s]) - cog_world(name, T[s])
        along = float(d @ axis)  # -staging at the staging pose, 0 in the slot
        lat = abs(float(d @ np.array([axis[1], -axis[0]])))
        if not (-cfg.staging_distance - cfg.stage_range - 25.0 < along < 5.0):
            return False
        frac = float(np.clip(1.0 + along / cfg.staging_distance, 0.0, 1.0))
        lat_tol = cfg.corridor_lat[0] + frac * (cfg.corridor_lat[1] - cfg.corridor_lat[0])
        ang_tol = cfg.corridor_ang[0] + frac * (cfg.corridor_ang[1] - cfg.corridor_ang[0])
        return lat < lat_tol and abs(wrap(poses[s, 2] - th)) < ang_tol

    def _staging_for(self, s: int, poses: NDArray[np.float64], T: NDArray[np.float64]) -> NDArray[np.float64]:
        """The second block's staging pose for ``poses``: on its insertion axis, at its own
        distance from the slot clipped to [staging_distance, staging_distance + stage_range]
        (a block further out is aligned where it is, not pulled in first)."""
        th = T[s, 2]
        axis = np.array([-math.sin(th), math.cos(th)])  # insertion direction
        name = BLOCK_NAMES[s]
        along = float((cog_world(name, poses[s]) - cog_world(name, T[s])) @ axis)
        lo = self.cfg.staging_distance + self._restage
        d = float(np.clip(-along, lo, max(lo, self.cfg.staging_distance + self.cfg.stage_range)))
        return self._staging_at(s, T, d - self.cfg.staging_distance)

    def _route(self, s: int, poses: NDArray[np.float64], st: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
        """(goal pose, remaining route length) of the second block towards staging pose ``st``.

        Behind the slot (along the insertion axis beyond ``detour_behind``) the goal is
        ``st`` itself; else the block goes around the placed block through a waypoint beside
        the goal rectangle (as :meth:`ExpertPolicy._detour`), on the side whose whole route
        (cost to the waypoint + waypoint to staging) is shorter, so the objective has no jump
        where the block crosses the rectangle's axis."""
        rel, axis, perp = self._insertion_frame(s, poses, st)
        if rel @ axis < -self.cfg.detour_behind:
            return st, 0.0
        name = BLOCK_NAMES[s]
        best = None
        for side in (1.0, -1.0):
            wp = self._detour_waypoint(s, st, side)
            rest = float(np.linalg.norm(cog_world(name, wp) - cog_world(name, st)))
            total = self._cost(s, poses[s], wp) + rest
            if best is None or total < best[0] - 1e-9:
                best = (total, wp, rest)
        return best[1], best[2]

    def _phase_objective(self, poses: NDArray[np.float64], score: dict | None = None) -> float:
        """As :class:`ExpertPolicy`, but in phase 2 the second block's goal is derived from the
        poses being scored (:meth:`_staging_for` and :meth:`_route`: the cost to the route's
        next pose plus the rest of the route), so the objective is a function of the state."""
        if self.phase != 2 or self.escape is not None:
            return super()._phase_objective(poses, score)
        swapped, f = self.plan  # type: ignore[misc]
        s = 1 - f
        T = target_poses(swapped)
        goal, rest = self._route(s, poses, self._staging_for(s, poses, T))
        name = BLOCK_NAMES[s]
        J = self._cost(s, poses[s], goal) + rest
        intr = sg.Polygon(outline_at(name, poses[s])).intersection(GOAL_RECT_BUF).area
        return J + self.cfg.disturb_weight * self._cost(f, poses[f], T[f]) + 0.1 * intr

    # ------------------------------------------------------------ candidates
    def _touching(self, poses: NDArray[np.float64], agent: NDArray[np.float64]):
        """(block, contact point, outward normal) of the block the pusher touches, or None."""
        p = sg.Point(agent)
        best = None
        for j, n in enumerate(BLOCK_NAMES):
            poly = sg.Polygon(outline_at(n, poses[j]))
            d = poly.exterior.distance(p)
            if d < R + self.cfg.contact_gap and not poly.contains(p) and (best is None or d < best[0]):
                best = (d, j, poly)
        if best is None:
            return None
        _, j, poly = best
        c = np.asarray(poly.exterior.interpolate(poly.exterior.project(p)).coords[0], dtype=float)
        n = agent - c
        ln = float(np.linalg.norm(n))
        if ln < 1e-6:
            return None
        return j, c, n / ln

    def _contact_candidates(self, j: int, c: NDArray[np.float64], n: NDArray[np.float64],
                            poses: NDArray[np.float64], vel: NDArray[np.float64]) -> list[Candidate]:
        """Pushes from the current contact: along the inward normal, tilted, along the
        current motion, and a turning push that follows the contact point."""
        dirs = [-n]
        for tilt in self.cfg.tilts:
            if tilt:
                t_hat = np.array([-n[1], n[0]])
                d = -n * math.cos(tilt) + t_hat * math.sin(tilt)
                dirs.append(d / np.linalg.norm(d))
        sp = float(np.linalg.norm(vel))
        if sp > self.cfg.min_speed and float(vel @ -n) / sp > 0.2:
            dirs.append(vel / sp)
        out = [Candidate(j, c, d, n, chained=True) for d in dirs]
        th = poses[j, 2]
        cs, sn = math.cos(-th), math.sin(-th)
        rel = c - poses[j, :2]
        lc = np.array([cs * rel[0] - sn * rel[1], sn * rel[0] + cs * rel[1]])
        ln_ = np.array([cs * n[0] - sn * n[1], sn * n[0] + cs * n[1]])
        out.append(Candidate(j, c, -n, n, track=True, local_contact=lc, local_normal=ln_, chained=True))
        return out

    def _lead_point(self, agent: NDArray[np.float64], vel: NDArray[np.float64]) -> NDArray[np.float64]:
        """The last target of a pusher at ``agent`` moving at ``vel`` (units/s) that follows
        evenly spaced targets: ``agent + vel * PD_LAG_S``."""
        return agent + vel * PD_LAG_S

    # ------------------------------------------------------------------- plan
    def plan_from(self, env: PushLEnv) -> list[NDArray[np.float64]]:
        """Targets (sim units) from the state of ``env`` alone (``env`` is not stepped)."""
        snap = env.save()
        poses = env.block_poses()
        agent = env.agent_pos
        vel = np.array(snap[14:16], dtype=float)
        plan = self.choose_plan(poses)
        self.plan = plan
        swapped, f = plan
        s = 1 - f
        T = target_poses(swapped)
        touch = self._touching(poses, agent)
        self.phase = self.phase_from(poses, plan, touch is not None and touch[0] == f)
        #: phase 1 only because a placing push in contact goes on (``place_slack`` > 1): the
        #: first block is already within the phase-2 tolerance
        self.refining = (self.phase == 1 and self.cfg.place_slack > 1.0
                         and self._first_placed(poses, plan, self.cfg.place_slack))
        self.escape = None
        self.relaxed = False
        phases = [self.phase]
        if self.phase == 1 and self._first_placed(poses, plan, self.cfg.insert_slack):
            phases.append(2)  # nothing improves the first block's fine placement: go on
        if self.phase == 3:
            phases.append(2)  # the insertion is stuck: align again (further out)
        for phase in phases:
            self.phase = phase
            self.s_goal = self._route(s, poses, self._staging_for(s, poses, T))[0]
            for relaxed in (False, True):
                self.relaxed = relaxed
                out = self._best(env, snap, poses, agent, vel, touch)
                if out is not None:
                    return out
        if phases[0] >= 2 or 2 in phases:
            # a local minimum next to the placed block: stage further out (within this call)
            self.phase = 2
            for extra in self.cfg.restage_steps:
                self._restage = extra
                self.s_goal = self._route(s, poses, self._staging_for(s, poses, T))[0]
                out = self._best(env, snap, poses, agent, vel, touch)
                if out is not None:
                    self._restage = 0.0
                    return out
            self._restage = 0.0
        # stuck: draw the active block off a wall, else back off the blocks
        self.phase, self.relaxed = phases[0], False
        active = f if self.phase == 1 else s
        if self._wall_distance(active, poses) < self.cfg.escape_wall_dist:
            g = cog_world(BLOCK_NAMES[active], poses[active])
            to_c = ARENA_CENTRE - g
            goal = g + to_c / max(float(np.linalg.norm(to_c)), 1e-6) * self.cfg.escape_distance
            self.escape = (active, goal, 1)
            out = self._best(env, snap, poses, agent, vel, touch)
            self.escape = None
            if out is not None:
                return out
        if self.debug:
            self.log.append(("backoff", self.phase))
        return self._back_off(poses, agent)

    def _back_off(self, poses: NDArray[np.float64], agent: NDArray[np.float64]) -> list:
        """Move the pusher ``backoff`` units away from the nearest block (towards the arena
        centre when it touches none)."""
        p = sg.Point(agent)
        polys = [sg.Polygon(outline_at(n, poses[j])) for j, n in enumerate(BLOCK_NAMES)]
        j = int(np.argmin([q.distance(p) for q in polys]))
        c = np.asarray(polys[j].exterior.interpolate(polys[j].exterior.project(p)).coords[0])
        away = agent - c
        if np.linalg.norm(away) < 1e-6 or polys[j].contains(p):
            away = ARENA_CENTRE - agent
        away = away / max(float(np.linalg.norm(away)), 1e-6)
        end = np.clip(agent + away * self.cfg.backoff, AGENT_MIN, AGENT_MAX)
        if np.linalg.norm(end - agent) < 0.5 * self.cfg.backoff:  # against a wall: to the centre
            to_c = ARENA_CENTRE - agent
            end = agent + to_c / max(float(np.linalg.norm(to_c)), 1e-6) * self.cfg.backoff
        return self._line_targets(agent, end, self.cfg.approach_speed)

    def _best(self, env: PushLEnv, snap, poses, agent, vel, touch) -> list | None:
        """The best primitive's targets for the current phase / goal settings, or None."""
        cfg = self.cfg
        J0 = self._objective(poses)
        obstacles = [sg.Polygon(outline_at(n, poses[j])) for j, n in enumerate(BLOCK_NAMES)]

        def contact(j: int) -> list[Candidate]:
            if touch is None or touch[0] != j:
                return []
            return self._contact_candidates(j, touch[1], touch[2], poses, vel)

        cands = self._candidate_pushes(poses, obstacles, contact)
        sp = float(np.linalg.norm(vel))
        lead = self._lead_point(agent, vel)
        # a moving pusher plans on from the target it is tracking, unless that lies in a block
        # (mid-push: only the contact candidates go on from there)
        start = agent
        if sp > cfg.min_speed and not any(o.distance(sg.Point(lead)) < R - 1.0 for o in obstacles):
            start = lead
        best_rate, best_targets = 1e-3, None
        for c in cands:
            origin = None
            if c.chained:
                # push on at once from the point the pusher already tracks (no run-in)
                run_in = []
                centre = c.contact + c.normal * (R + 0.5)
                origin = centre + c.direction * max(0.0, float((lead - centre) @ c.direction))
            else:
                run_in = self._run_in(c, start, poses)
                if run_in is None:
                    continue
            res = self._rollout_lengths(snap, c, run_in, J0, origin)
            if res is None:
                continue
            rate = res[0]
            d0 = res[1][0] - lead
            if (rate > 0 and sp > cfg.min_speed and np.linalg.norm(d0) > 1e-6
                    and float(d0 @ vel) / (sp * float(np.linalg.norm(d0))) > cfg.continue_cos):
                rate *= cfg.continue_bonus
            if rate > best_rate:
                best_rate, best_targets, best_c = rate, res[1], c
        if self.debug and best_targets is not None:
            kind = ("T" if best_c.track else "S") + ("c" if best_c.chained else "")
            self.log.append((self.phase, self.plan, best_c.block, kind, round(J0, 1), round(best_rate, 2), len(best_targets), bool(self.relaxed), self.escape is not None))
        return best_targets

    def act(self, obs: NDArray[np.float64], env: PushLEnv) -> NDArray[np.float64]:
        #: did this call plan from the state? (False: it executes a target buffered before;
        #: recorded per step in the demonstrations as ``plan_start``)
        self.planned = not self.pending
        if not self.pending:
            targets = self.plan_from(env)
            k = self.cfg.replan_every
            self.pending = list(targets if k is None else targets[:k])
        t = np.clip(self.pending.pop(0), AGENT_MIN - 5, AGENT_MAX + 5)
        return np.asarray(t, dtype=float)
