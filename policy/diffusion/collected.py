"""Collected (on-policy, expert-labelled) training windows: the ``s2r.dagger`` HDF5 file.

Written by ``s2r policy collect`` (:mod:`policy.pushl.dagger`), read by ``s2r policy train
--extra-data``. A file of its own, beside the demonstrations (the demonstrations file is
never modified); all arrays in sim units::

    /                               attrs: format = "s2r.dagger", version = 1
    /dagger                         attrs: checkpoint (path), checkpoint_sha256, variant,
                                           T_s, T_a, T_p, seeds (int64[E]), max_steps,
                                           expert, expert_config (JSON), replan_every,
                                           episodes, windows, successes, labels,
                                           label_seconds (s, summed over workers), workers,
                                           actor ("policy" or "perturbed-expert"),
                                           disturbances, perturb_config (JSON or null)
    /dagger/windows/states          float32 (N, T_p, 30)  Push-L observations
    /dagger/windows/actions         float32 (N, T_p, 2)   absolute pusher targets
    /dagger/windows/valid           bool    (N, T_p)      False on padded steps
    /dagger/windows/expert          bool    (N, T_p)      True where the action is the expert's label
    /dagger/windows/episode         int32   (N,)          rollout index
    /dagger/windows/step            int32   (N,)          the rollout step t labelled
    /dagger/rollouts/seed           int64   (E,)
    /dagger/rollouts/init_state     float64 (E, 8)        state given to set_state (before settling)
    /dagger/rollouts/success        bool    (E,)          the policy's own rollout succeeded
    /dagger/rollouts/steps          int32   (E,)
    /dagger/rollouts/max_reward     float64 (E,)
    /dagger/rollouts/actions        float64 (sum steps, 2) the actor's executed targets
    /dagger/rollouts/episode_ends   int64   (E,)          exclusive ends into ``actions``

A window has the layout of a demonstration window of
:class:`policy.diffusion.dataset.WindowSampler`: ``T_p`` steps starting ``T_s - 1`` steps
before the labelled step t (index ``T_s - 1`` is step t), ``actions[k]`` applied at
``states[k]``. Indices ``0 .. T_s - 1`` hold the states the policy observed (its own
history) and indices ``0 .. T_s - 2`` the actions the policy executed there; from index
``T_s - 1`` on, the actions are the expert's, continued from the exact simulator state of
step t, and the states the ones they produced. So the whole window is one physical
trajectory. Steps before the episode's start and after the expert's continuation reached
success repeat the first / last real step and are flagged invalid, as in the demonstration
windows.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from policy.diffusion.dataset import WindowSampler, arrays_fingerprint, load_demonstrations, open_hdf5
from s2r.core.errors import ConfigError

FORMAT = "s2r.dagger"
VERSION = 1
#: the window arrays, in fingerprint order
WINDOW_KEYS = ("states", "actions", "valid", "expert", "episode", "step")
ROLLOUT_KEYS = ("seed", "init_state", "success", "steps", "max_reward", "actions", "episode_ends")


@dataclass
class CollectedWindows:
    """The windows of one collected file (arrays as in the module doc)."""

    states: np.ndarray
    actions: np.ndarray
    valid: np.ndarray
    expert: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    rollouts: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    def __len__(self) -> int:
        return int(len(self.states))

    @property
    def T_p(self) -> int:
        return int(self.states.shape[1])

    @property
    def fingerprint(self) -> str:
        """sha256 over the window arrays (:func:`policy.diffusion.dataset.arrays_fingerprint`)."""
        return arrays_fingerprint([(k, getattr(self, k)) for k in WINDOW_KEYS])

    def summary(self) -> dict[str, Any]:
        """What a checkpoint records of this file."""
        return {
            "path": self.source,
            "kind": self.attrs.get("kind", "collected"),
            "fingerprint": self.fingerprint,
            "windows": len(self),
            "episodes": int(self.attrs.get("episodes", len(self.rollouts.get("seed", [])))),
            "checkpoint_sha256": self.attrs.get("checkpoint_sha256"),
        }


def write_collected(path: str | Path, windows: CollectedWindows) -> Path:
    """Write ``windows`` (its arrays, rollouts and ``attrs``) to ``path`` atomically."""
    import h5py

    from s2r.core.atomic import atomic_path

    kw = dict(compression="gzip", compression_opts=4, shuffle=True)
    with atomic_path(path, suffix=".hdf5") as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["version"] = VERSION
            g = f.create_group("dagger")
            for k, v in windows.attrs.items():
                g.attrs[k] = json.dumps(v) if isinstance(v, (dict, list)) and k != "seeds" else v
            w = g.create_group("windows")
            for k in WINDOW_KEYS:
                a = np.asarray(getattr(windows, k))
                w.create_dataset(k, data=a, **(kw if a.size else {}))
            r = g.create_group("rollouts")
            for k in ROLLOUT_KEYS:
                a = np.asarray(windows.rollouts[k])
                r.create_dataset(k, data=a, **(kw if a.size else {}))
    return Path(path)


def load_collected(path: str | Path, T_p: int | None = None, T_s: int | None = None) -> CollectedWindows:
    """Read a file written by :func:`write_collected`.

    ``T_p`` / ``T_s``: refuse windows of another layout (a checkpoint with other horizons
    collected them).

    Raises:
        ConfigError: missing, unreadable, not an ``s2r.dagger`` file, bad shapes, NaN.
    """

    path = Path(path)
    f = open_hdf5(path, "collected windows")
    with f:
        if f.attrs.get("format") != FORMAT or "dagger/windows" not in f:
            hint = " (a demonstrations file? pass it as --data or --extra-demos)" if "data" in f else ""
            raise ConfigError(f"collected windows {path}: not an {FORMAT} file (written by `s2r policy collect`){hint}")
        if int(f.attrs.get("version", -1)) > VERSION:
            raise ConfigError(f"collected windows {path}: version {f.attrs.get('version')} is newer than supported {VERSION}")
        g = f["dagger"]
        try:
            arrays = {k: np.asarray(g["windows"][k]) for k in WINDOW_KEYS}
            rollouts = {k: np.asarray(g["rollouts"][k]) for k in ROLLOUT_KEYS}
        except KeyError as exc:
            raise ConfigError(f"collected windows {path}: /dagger lacks {exc}") from exc
        attrs: dict[str, Any] = {}
        for k, v in g.attrs.items():
            if isinstance(v, str) and v[:1] in "[{":
                v = json.loads(v)
            attrs[k] = v.tolist() if isinstance(v, np.ndarray) else v.item() if isinstance(v, np.generic) else v
    s, a, v = arrays["states"], arrays["actions"], arrays["valid"]
    if s.ndim != 3 or a.shape[:2] != s.shape[:2] or v.shape != s.shape[:2] or a.shape[-1] != 2 or s.shape[-1] != 30:
        raise ConfigError(f"collected windows {path}: shapes states {s.shape}, actions {a.shape}, valid {v.shape}: "
                          "expected (N, T_p, 30), (N, T_p, 2), (N, T_p)")
    if not (np.isfinite(s).all() and np.isfinite(a).all()):
        raise ConfigError(f"collected windows {path}: states or actions hold NaN or inf")
    for name, want, have in (("T_p", T_p, s.shape[1]), ("T_s", T_s, attrs.get("T_s"))):
        if want is not None and have != want:
            raise ConfigError(f"collected windows {path}: {name} = {have}, the policy trained here has {name} = {want} "
                              "(collect with a checkpoint of the same horizons)")
    return CollectedWindows(
        states=s.astype(np.float32), actions=a.astype(np.float32), valid=v.astype(bool),
        expert=arrays["expert"].astype(bool), episode=arrays["episode"], step=arrays["step"],
        rollouts=rollouts, attrs=attrs, source=str(path),
    )


def windows_from_demonstrations(path: str | Path, T_p: int, T_s: int, T_a: int,
                                windows: str = "plan-starts") -> CollectedWindows:
    """The training windows of a demonstrations file as fixed windows, to be drawn as an extra
    source (``s2r policy train --extra-demos``, its share set by ``--extra-fraction``).

    Each window is exactly the one :class:`policy.diffusion.dataset.WindowSampler` would draw
    from ``path`` with these horizons and ``windows`` (``"plan-starts"`` or ``"all"``; padded
    and flagged the same way); ``expert`` is True throughout (every action is the
    demonstrator's), ``episode`` / ``step`` the episode index and the labelled step. The
    checkpoint records it with ``kind = "demonstrations"``.

    Raises:
        ConfigError: the file cannot be read as demonstrations, or lacks ``plan_start``
            for ``windows="plan-starts"``.
    """
    import torch

    demos = load_demonstrations(path)
    sampler = WindowSampler(demos, T_p=T_p, T_s=T_s, T_a=T_a, windows=windows)
    which = torch.arange(sampler.n_demo)
    states, actions, valid = sampler.get(which)
    # (a window's start may lie before its episode's first step: its episode is the one of lo)
    episode = np.searchsorted(demos.episode_ends, sampler.lo, side="right").astype(np.int32)
    step = (sampler.starts - sampler.lo + T_s - 1).astype(np.int32)
    return CollectedWindows(
        states=states.numpy().astype(np.float32), actions=actions.numpy().astype(np.float32),
        valid=valid.numpy().astype(bool), expert=np.ones(valid.shape, dtype=bool), episode=episode, step=step,
        rollouts={}, attrs={"kind": "demonstrations", "episodes": demos.num_episodes, "windows_kept": windows,
                            "demonstrations_fingerprint": demos.fingerprint, "T_s": T_s, "T_a": T_a},
        source=str(path),
    )
