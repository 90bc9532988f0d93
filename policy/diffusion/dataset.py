"""Push-L demonstrations (robomimic-style HDF5) as fixed-length training windows.

File layout read here: ``/data/demo_<i>/obs/keypoints`` (T, 28) and ``obs/agent_pos`` (T, 2)
in sim units, ``/data/demo_<i>/actions`` (T, 2) absolute pusher targets (sim units);
``actions[t]`` is applied at observation ``t``. A state is ``[keypoints, agent_pos]`` (30,),
the Push-L observation layout of ``policy.pushl.task``.

Windows (as Diffusion Policy's sequence sampler): ``T_p`` steps starting at every
``start`` in ``[-(T_s - 1), L - T_p + T_a - 1]``; indices outside the episode repeat its
first / last step and are flagged invalid (:func:`window_indices`; the collected windows
of :mod:`policy.diffusion.collected` are built by the same rule). The diffusion loss
scores padded steps like real ones (a window past an episode's end teaches "stay"); the
inverse-dynamics loss skips the windows that touch one.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from policy.diffusion.config import WINDOW_SETS
from policy.pushl.task import ARENA_HI, ARENA_LO
from s2r.core.errors import ConfigError
from transforms.blocks import goal_rectangle_centre


#: Width of ``obs/keypoints``: 2 blocks x 7 keypoints x (u, v).
KEYPOINT_WIDTH = 28


@dataclass
class Demonstrations:
    """All episodes concatenated: states (N, S), actions (N, A), episode_ends (E,) exclusive."""

    states: np.ndarray
    actions: np.ndarray
    episode_ends: np.ndarray
    fingerprint: str
    source: str = ""
    #: (N,) bool: the expert planned from the state at that step (``plan_start`` of every
    #: episode); None when the file does not record it
    plan_start: np.ndarray | None = None

    @property
    def num_episodes(self) -> int:
        return int(len(self.episode_ends))

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self.episode_ends[:-1]])


def _demo_key(name: str) -> tuple[int, str]:
    m = re.fullmatch(r"demo_(\d+)", name)
    return (int(m.group(1)) if m else 1 << 30, name)


def arrays_fingerprint(items: list[tuple[str, np.ndarray]]) -> str:
    """sha256 over (name, dtype, shape, bytes) of each array, in the given order."""
    h = hashlib.sha256()
    for name, a in items:
        a = np.ascontiguousarray(a)
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return "sha256:" + h.hexdigest()


def open_hdf5(path: Path, what: str):
    """``h5py.File(path, "r")``, or :class:`ConfigError` naming ``what`` and ``path`` when the
    file is missing or not a readable HDF5 file."""
    import h5py

    if not path.is_file():
        raise ConfigError(f"{what} {path}: no such file")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise ConfigError(f"{what} {path}: not a readable HDF5 file ({exc})") from exc


def load_demonstrations(path: str | Path) -> Demonstrations:
    """Read every ``/data/demo_<i>`` of ``path`` (sorted by i).

    Raises:
        ConfigError: the file is missing, unreadable or lacks the expected datasets.
    """
    path = Path(path)
    f = open_hdf5(path, "demonstrations")
    states, actions, ends, fp_items, plan = [], [], [], [], []
    with f:
        if "data" not in f:
            hint = " (collected windows: pass them as --extra-data)" if "dagger" in f else ""
            raise ConfigError(f"demonstrations {path}: no /data group (expected robomimic layout /data/demo_<i>){hint}")
        names = sorted(f["data"].keys(), key=_demo_key)
        n = 0
        for name in names:
            g = f["data"][name]
            try:
                kp = np.asarray(g["obs/keypoints"], dtype=np.float32)
                ag = np.asarray(g["obs/agent_pos"], dtype=np.float32)
                ac = np.asarray(g["actions"], dtype=np.float32)
            except KeyError as exc:
                raise ConfigError(
                    f"demonstrations {path}: /data/{name} lacks {exc} (needs obs/keypoints, obs/agent_pos, actions)"
                ) from exc
            if not (len(kp) == len(ag) == len(ac)) or kp.ndim != 2 or ag.shape[-1] != 2 or ac.shape[-1] != 2:
                raise ConfigError(
                    f"demonstrations {path}: /data/{name} shapes keypoints {kp.shape}, agent_pos {ag.shape}, "
                    f"actions {ac.shape}: expected (T, K), (T, 2), (T, 2) with the same T"
                )
            if kp.shape[-1] != KEYPOINT_WIDTH:
                raise ConfigError(
                    f"demonstrations {path}: /data/{name}/obs/keypoints has width {kp.shape[-1]}, expected "
                    f"{KEYPOINT_WIDTH} (7 keypoints x (u, v) per block, transforms.blocks)"
                )
            for key, arr in (("obs/keypoints", kp), ("obs/agent_pos", ag), ("actions", ac)):
                bad = ~np.isfinite(arr)
                if bad.any():
                    row = int(np.argwhere(bad)[0][0])
                    raise ConfigError(
                        f"demonstrations {path}: /data/{name}/{key} holds NaN or inf ({int(bad.sum())} values, "
                        f"first at step {row}); fix or drop that episode"
                    )
            if len(kp) == 0:
                continue
            if "plan_start" in g:
                ps = np.asarray(g["plan_start"]).astype(bool).reshape(-1)
                if len(ps) != len(kp):
                    raise ConfigError(f"demonstrations {path}: /data/{name}/plan_start has {len(ps)} steps, "
                                      f"the episode {len(kp)}")
                plan.append(ps)
                fp_items.append((f"{name}/plan_start", ps))
            else:
                plan.append(None)
            states.append(np.concatenate([kp, ag], axis=1))
            actions.append(ac)
            n += len(kp)
            ends.append(n)
            fp_items += [(f"{name}/keypoints", kp), (f"{name}/agent_pos", ag), (f"{name}/actions", ac)]
    if not states:
        raise ConfigError(f"demonstrations {path}: no non-empty /data/demo_<i> episodes")
    plan_start = np.concatenate(plan) if all(p is not None for p in plan) else None
    return Demonstrations(
        np.concatenate(states), np.concatenate(actions), np.asarray(ends), arrays_fingerprint(fp_items), str(path),
        plan_start,
    )


#: Centre of the goal rectangle (sim units), the fixed point of the ``rot180`` augmentation.
_GOAL_CENTRE = goal_rectangle_centre()

#: Training-window augmentations (``TrainConfig.augment``).
AUGMENTATIONS = ("none", "rot180")


def turn_about_goal_centre(points: np.ndarray) -> np.ndarray:
    """Turn (u, v) pairs by pi about the goal rectangle's centre: ``p' = 2 c - p``.

    ``points`` (..., 2 k) holds k flattened (u, v) pairs in sim units (a Push-L state, its
    keypoints, or actions). Turning the whole scene by pi about the rectangle centre maps
    the nominal tiling onto the swapped one (:func:`policy.pushl.expert.target_poses`), and
    both count as success, so a turned demonstration solves the turned initial state (the
    walls are not symmetric about that point: see :class:`WindowSampler`). Block
    identities and keypoint order are unchanged (keypoint k of a block at pose (t, theta)
    goes to keypoint k at (2 c - t, theta + pi)).
    """
    p = np.asarray(points)
    c = np.tile(np.asarray(_GOAL_CENTRE, dtype=p.dtype), p.shape[-1] // 2)
    return 2 * c - p


def window_starts(L: int, T_p: int, T_s: int, T_a: int) -> np.ndarray:
    """Window starts of an episode of ``L`` steps: every start in ``[-(T_s - 1), L - T_p + T_a - 1]``
    (at least the first), relative to the episode's first step."""
    return np.arange(-(T_s - 1), max(L - T_p + T_a - 1, -(T_s - 1)) + 1)


def window_indices(starts: np.ndarray, lo: np.ndarray, hi: np.ndarray, T_p: int) -> tuple[np.ndarray, np.ndarray]:
    """Windows starting at ``starts`` (B,) of episodes spanning steps ``lo .. hi`` (B,), inclusive
    -> step indices (B, T_p), outside the episode its first / last step, and the in-episode
    flags (B, T_p) (``valid``)."""
    idx = np.asarray(starts)[:, None] + np.arange(T_p)[None]
    lo, hi = np.asarray(lo)[:, None], np.asarray(hi)[:, None]
    return np.clip(idx, lo, hi), (idx >= lo) & (idx <= hi)


def inside_arena(points: np.ndarray, arena: tuple[float, float] = (ARENA_LO, ARENA_HI)) -> np.ndarray:
    """(..., 2 k) flattened (u, v) pairs -> (...) bool: every coordinate within ``arena`` (sim units)."""
    return np.all((points >= arena[0]) & (points <= arena[1]), axis=-1)


class WindowSampler:
    """Random training windows (normalisation is applied by the caller).

    Windows ``0 .. n_demo - 1`` are the demonstrations' (every start of every episode);
    ``extra`` (collected files, :mod:`policy.diffusion.collected`) adds its fixed windows
    after them, file by file. :meth:`sample` draws uniformly over all windows, so each
    source is drawn in proportion to its window count (:meth:`source_of` tells which).

    ``augment="rot180"``: each window whose turned copy (:func:`turn_about_goal_centre`)
    stays inside the arena (every point of its T_p steps, states and actions, within
    ``arena``, default the walls' centre lines, sim units) is drawn turned with probability 1/2. Windows near a wall are never turned:
    their turned copy would put blocks where the walls are. Collected windows are turned
    by the same rule.

    ``windows="plan-starts"``: only the demonstration windows whose labelled step (index
    ``T_s - 1``) is a step where the expert planned from the state (``demos.plan_start``).
    Inside a chunk the demonstrated future is the plan made up to ``replan_every - 1`` steps
    earlier, which a fresh plan from the same state contradicts by a median of 4 sim units
    (p90 23; ``benchmarks/expert_chunk_consistency.py``); at a plan start it is a function
    of the state. Collected windows are labelled from their own state and always kept.
    """

    def __init__(self, demos: Demonstrations, T_p: int, T_s: int, T_a: int, augment: str = "none",
                 arena: tuple[float, float] = (ARENA_LO, ARENA_HI), extra: Sequence[Any] = (),
                 extra_fraction: float = 0.0, windows: str = "all") -> None:
        if augment not in AUGMENTATIONS:
            raise ConfigError(f"augment = {augment!r}: expected one of {', '.join(AUGMENTATIONS)}")
        if windows not in WINDOW_SETS:
            raise ConfigError(f"windows = {windows!r}: expected one of {', '.join(WINDOW_SETS)}")
        if windows == "plan-starts" and demos.plan_start is None:
            raise ConfigError(f"demonstrations {demos.source}: no plan_start in every episode (files written before "
                              "session 8, or by the legacy expert); regenerate them with `s2r pushl demos` or train "
                              "with --windows all")
        self.demos = demos
        self.T_p = T_p
        self.augment = augment
        self.extra_fraction = float(extra_fraction)
        starts, lo, hi = [], [], []
        for s0, e0 in zip(demos.episode_starts, demos.episode_ends):
            st = window_starts(int(e0 - s0), T_p, T_s, T_a)
            if windows == "plan-starts":
                # keep the windows whose labelled step t = start + T_s - 1 is one where the expert
                # planned from the state: their future is a function of the state at t
                st = st[demos.plan_start[s0 + st + T_s - 1]]
            starts.append(s0 + st)
            lo.append(np.full(len(st), s0))
            hi.append(np.full(len(st), e0 - 1))
        self.starts = np.concatenate(starts)
        self.lo = np.concatenate(lo)
        self.hi = np.concatenate(hi)
        self.states = torch.as_tensor(demos.states)
        self.actions = torch.as_tensor(demos.actions)
        self.turnable = np.zeros(len(self.starts), dtype=bool)
        if augment == "rot180":
            ts, ta = turn_about_goal_centre(demos.states), turn_about_goal_centre(demos.actions)
            inside = inside_arena(ts, arena) & inside_arena(ta, arena)
            bad = np.concatenate([[0], np.cumsum(~inside)])  # bad[i] = outside steps before i
            first = np.clip(self.starts, self.lo, self.hi)
            last = np.clip(self.starts + T_p - 1, self.lo, self.hi)
            self.turnable = (bad[last + 1] - bad[first]) == 0
            self.turned_states = torch.as_tensor(ts)
            self.turned_actions = torch.as_tensor(ta)
        # collected windows (fixed, already padded and flagged)
        self.n_demo = int(len(self.starts))
        self.extra_counts = [len(x) for x in extra]
        for x in extra:
            if x.states.shape[1:] != (T_p, demos.states.shape[1]) or x.actions.shape[1:] != (T_p, demos.actions.shape[1]):
                raise ConfigError(f"collected windows {x.source}: windows {x.states.shape[1:]} / {x.actions.shape[1:]}, "
                                  f"the demonstrations give ({T_p}, {demos.states.shape[1]}) / ({T_p}, {demos.actions.shape[1]})")
        S0, A0 = demos.states.shape[1], demos.actions.shape[1]
        xs = np.concatenate([x.states for x in extra]) if extra else np.zeros((0, T_p, S0), np.float32)
        xa = np.concatenate([x.actions for x in extra]) if extra else np.zeros((0, T_p, A0), np.float32)
        xv = np.concatenate([x.valid for x in extra]) if extra else np.zeros((0, T_p), bool)
        self.extra_states, self.extra_actions = torch.as_tensor(xs), torch.as_tensor(xa)
        self.extra_valid = torch.as_tensor(xv)
        self.extra_turnable = np.zeros(len(xs), dtype=bool)
        if augment == "rot180" and len(xs):
            txs, txa = turn_about_goal_centre(xs), turn_about_goal_centre(xa)
            self.extra_turnable = (inside_arena(txs, arena) & inside_arena(txa, arena)).all(axis=1)
            self.extra_turned_states, self.extra_turned_actions = torch.as_tensor(txs), torch.as_tensor(txa)

    def __len__(self) -> int:
        return self.n_demo + int(len(self.extra_states))

    def source_of(self, which: np.ndarray) -> np.ndarray:
        """Window indices (B,) -> their source: 0 = the demonstrations, i = the i-th extra file."""
        bounds = np.cumsum([self.n_demo, *self.extra_counts])
        return np.searchsorted(bounds, np.asarray(which), side="right")

    def _step_indices(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Demonstration windows ``w`` (B,) -> their steps' indices (B, T_p) into the concatenated
        arrays (outside the episode: its first / last step) and the in-episode flags (B, T_p)."""
        return window_indices(self.starts[w], self.lo[w], self.hi[w], self.T_p)

    def normalizer_data(self) -> tuple[np.ndarray, np.ndarray]:
        """States and actions the normalisers must cover: the demonstrations and the collected
        windows, plus the turned steps of turnable windows when augmenting."""
        S, A = [self.demos.states], [self.demos.actions]
        if len(self.extra_states):
            S.append(self.extra_states.numpy().reshape(-1, S[0].shape[1]))
            A.append(self.extra_actions.numpy().reshape(-1, A[0].shape[1]))
        if self.augment != "none" and self.turnable.any():
            idx = np.unique(self._step_indices(np.flatnonzero(self.turnable))[0])
            S.append(self.turned_states.numpy()[idx])
            A.append(self.turned_actions.numpy()[idx])
        if self.augment != "none" and self.extra_turnable.any():
            S.append(self.extra_turned_states.numpy()[self.extra_turnable].reshape(-1, S[0].shape[1]))
            A.append(self.extra_turned_actions.numpy()[self.extra_turnable].reshape(-1, A[0].shape[1]))
        if len(S) == 1:
            return S[0], A[0]
        return np.concatenate(S), np.concatenate(A)

    def get(self, which: torch.Tensor, turn: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Windows ``which`` (B,) -> states (B, T_p, S), actions (B, T_p, A), valid (B, T_p).

        ``turn`` (B,) bool: draw those windows turned (only where they are turnable)."""
        w = which.numpy()
        x = w >= self.n_demo
        if not x.any():
            return self._get_demo(w, turn)
        B = len(w)
        S = torch.empty((B, self.T_p, self.extra_states.shape[-1]), dtype=self.extra_states.dtype)
        A = torch.empty((B, self.T_p, self.extra_actions.shape[-1]), dtype=self.extra_actions.dtype)
        V = torch.empty((B, self.T_p), dtype=torch.bool)
        d, xt = torch.as_tensor(~x), torch.as_tensor(x)
        if (~x).any():
            S[d], A[d], V[d] = self._get_demo(w[~x], None if turn is None else turn[d])
        j = torch.as_tensor(w[x] - self.n_demo)
        Sx, Ax = self.extra_states[j], self.extra_actions[j]
        if turn is not None and self.augment != "none":
            t = (turn[xt] & torch.as_tensor(self.extra_turnable[j.numpy()]))[:, None, None]
            Sx = torch.where(t, self.extra_turned_states[j], Sx)
            Ax = torch.where(t, self.extra_turned_actions[j], Ax)
        S[xt], A[xt], V[xt] = Sx, Ax, self.extra_valid[j]
        return S, A, V

    def _get_demo(self, w: np.ndarray, turn: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        idx_np, valid = self._step_indices(w)
        idx = torch.as_tensor(idx_np)
        S, A = self.states[idx], self.actions[idx]
        if turn is not None and self.augment != "none":
            t = (turn & torch.as_tensor(self.turnable[w]))[:, None, None]
            S = torch.where(t, self.turned_states[idx], S)
            A = torch.where(t, self.turned_actions[idx], A)
        return S, A, torch.as_tensor(valid)

    def sample(self, batch: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``batch`` windows drawn uniformly over all windows (see :meth:`sample_indexed`)."""
        return self.sample_indexed(batch, generator)[1:]

    def sample_indexed(self, batch: int, generator: torch.Generator
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(which (B,), states, actions, valid): uniform over all windows (with
        ``extra_fraction`` > 0 and collected windows: each item from the collected ones with
        that probability, else from the demonstrations'), each turned with probability 1/2
        when augmenting (where turnable)."""
        n_extra = len(self) - self.n_demo
        if self.extra_fraction > 0 and n_extra > 0:
            from_extra = torch.rand(batch, generator=generator) < self.extra_fraction
            which = torch.where(from_extra, self.n_demo + torch.randint(n_extra, (batch,), generator=generator),
                                torch.randint(self.n_demo, (batch,), generator=generator))
        else:
            which = torch.randint(len(self), (batch,), generator=generator)
        if self.augment == "none":
            return (which, *self.get(which))
        return (which, *self.get(which, torch.rand(batch, generator=generator) < 0.5))
