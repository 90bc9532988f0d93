"""Policy checkpoints: one torch file with everything needed to sample, resume and audit.

Keys (``format = "s2r.policy_checkpoint"``, ``version = 1``):
    policy_config, train_config   plain dicts of the dataclasses
    normalizers                   {"state": {...}, "action": {...}} per-dimension offset / scale
    ema                           EMA weights (used for inference) and its update count
    model, optimizer              raw weights and AdamW state (absent in exported files)
    timestep_sampler              loss-aware sampler history (tensors)
    rng                           torch generator state of the trainer
    step, train_seconds           optimiser steps done, training wall time (s)
    dataset                       {"fingerprint", "path", "episodes", "samples"} of the demonstrations,
                                  plus "extra" (one {"path", "fingerprint", "windows", "episodes",
                                  "checkpoint_sha256", "outside_normalizer"} per collected file),
                                  "windows" ({"demos": n, "extra": [n, ...]}), "sampled" (windows
                                  drawn per source so far: demos, then each extra file), "mixing"
    init_from                     fine-tuning runs: {"path", "sha256", "step", "dataset"} of the
                                  checkpoint whose weights, EMA and normalisers started the run
    history                       periodic evaluation records
Files are written atomically; only tensors and plain python are stored, so they load with
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from s2r.core.atomic import atomic_path
from s2r.core.errors import ConfigError

FORMAT = "s2r.policy_checkpoint"
VERSION = 1
#: keys dropped by :func:`export_checkpoint` (not needed to run the policy)
TRAINING_ONLY_KEYS = ("model", "optimizer", "timestep_sampler", "rng")


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (plus format / version) to ``path`` atomically."""
    data = {"format": FORMAT, "version": VERSION, **payload}
    with atomic_path(path, suffix=".pt.tmp") as tmp:
        torch.save(data, tmp)
    return Path(path)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Raises:
        ConfigError: missing file, not a torch file, or not a policy checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"policy checkpoint {path}: no such file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a bad file
        raise ConfigError(
            f"policy checkpoint {path}: cannot be read as a torch checkpoint ({type(exc).__name__}); expected "
            "a .pt file written by `s2r policy train` or `s2r policy export`"
        ) from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ConfigError(f"policy checkpoint {path}: not an s2r policy checkpoint (format {FORMAT!r} expected)")
    if int(data.get("version", -1)) > VERSION:
        raise ConfigError(f"policy checkpoint {path}: version {data.get('version')} is newer than supported {VERSION}")
    check_checkpoint(data, path)
    return data


def check_checkpoint(data: dict[str, Any], path: str | Path) -> None:
    """Raise :class:`ConfigError` naming the key when a checkpoint lacks what running the
    policy needs (config, normalisers, EMA weights) or holds NaN / inf weights."""
    for key in ("policy_config", "normalizers", "ema"):
        if not isinstance(data.get(key), dict):
            raise ConfigError(f"policy checkpoint {path}: missing key '{key}' (a damaged or foreign file?)")
    norms = data["normalizers"]
    for key in ("state", "action"):
        if not isinstance(norms.get(key), dict):
            raise ConfigError(f"policy checkpoint {path}: missing key 'normalizers.{key}'")
    if not isinstance(data["ema"].get("model"), dict):
        raise ConfigError(f"policy checkpoint {path}: missing key 'ema.model' (the EMA weights)")
    for where, sd in (("ema.model", data["ema"]["model"]), ("normalizers.state", norms["state"]),
                      ("normalizers.action", norms["action"])):
        for name, v in sd.items():
            if torch.is_tensor(v):
                bad = v.is_floating_point() and not bool(torch.isfinite(v).all())
            else:
                try:
                    bad = not bool(np.all(np.isfinite(np.asarray(v, dtype=float))))
                except (TypeError, ValueError):
                    bad = True
            if bad:
                raise ConfigError(f"policy checkpoint {path}: {where}.{name} contains NaN or inf "
                                  "(trained on bad data?)")


def export_checkpoint(src: str | Path, dst: str | Path, extra: dict[str, Any] | None = None,
                      diffusion: dict[str, Any] | None = None) -> Path:
    """Copy ``src`` to ``dst`` without the training-only state (a small file to ship);
    ``extra`` keys (plain python / tensors) are added or replace the copied ones.

    ``diffusion``: sampling settings (:func:`policy.diffusion.config.with_sampling`
    keywords, e.g. ``{"candidates": 8, "temperature": 1.0}``) written into the exported
    policy config, validated first (:class:`ConfigError` names a bad one), so the file
    samples that way with no flags; also recorded as ``exported_sampling``."""
    from policy.diffusion.config import to_dict
    from policy.diffusion.runtime import sampled_config

    data = load_checkpoint(src)
    slim = {k: v for k, v in data.items() if k not in TRAINING_ONLY_KEYS and k not in ("format", "version")}
    slim["exported_from"] = str(src)
    if diffusion:
        slim["policy_config"] = to_dict(sampled_config(data, diffusion))
        slim["exported_sampling"] = dict(diffusion)
    slim.update(extra or {})
    return save_checkpoint(dst, slim)


def file_sha256(path: str | Path) -> str:
    """``"sha256:<hex>"`` of a file's bytes (which checkpoint collected / started a run)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return "sha256:" + h.hexdigest()


def check_fingerprint(ckpt: dict[str, Any], fingerprint: str, ckpt_path: str | Path, data_path: str | Path) -> None:
    """Raise :class:`ConfigError` unless the checkpoint was trained on data with ``fingerprint``."""
    have = (ckpt.get("dataset") or {}).get("fingerprint")
    if have != fingerprint:
        raise ConfigError(
            f"policy checkpoint {ckpt_path} was trained on a different dataset: its fingerprint is {have}, "
            f"{data_path} has {fingerprint}. Resume with the original --data file, or train into a new --out folder (to fine-tune on new data: --init CKPT)."
        )
