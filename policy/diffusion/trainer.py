"""One trainer for the three variants (same data pipeline, optimiser and budget).

Per step: sample ``batch_size`` windows, normalise, draw timesteps (uniform or loss-aware
with importance weights) and noise from one seeded generator, compute
``beta * L_pred + (1 - beta) * L_inv`` (ours) or ``L_pred``, AdamW step with warm-up +
cosine learning rate, EMA update. ``last.pt`` is written every ``checkpoint_every`` steps
(atomically) and at the end; EMA-only snapshots ``ema_<step>.pt`` every ``snapshot_every``
steps; with ``eval_every`` a few closed-loop episodes are run and ``best.pt`` keeps the best.
Resuming restores weights, optimiser, EMA, sampler history and the generator, so an
interrupted run continues exactly; it refuses a different dataset (fingerprint).

``device`` (:func:`resolve_device`: ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"``) is where
the network, its EMA and the optimiser live and the loss is computed. The batches, timesteps
and noise are still drawn on the CPU from the run's one generator and then moved there, so a
run draws the same batches and noise wherever it trains, and checkpoints hold CPU tensors
(a run trained on a GPU resumes, exports and plans on a CPU).

Collected windows (``extra_data``, :mod:`policy.diffusion.collected`) are drawn together
with the demonstration windows, uniformly over all windows (``extra_fraction``: that share
of each batch from the collected ones). Fine-tuning (``init``) starts
a new run from another checkpoint's weights, EMA and normalisers (kept: the network's
input / output scaling must not change under its weights) with a fresh optimiser and
learning-rate schedule, on any data; the checkpoint records where it started
(``init_from``) and every file with its fingerprint and window count.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from policy.diffusion.checkpoint import check_fingerprint, file_sha256, load_checkpoint, save_checkpoint
from policy.diffusion.collected import CollectedWindows, load_collected, windows_from_demonstrations
from policy.diffusion.config import (
    PolicyConfig,
    TrainConfig,
    lookup,
    policy_config_from_dict,
    to_dict,
    train_config_from_dict,
    with_overrides,
)
from policy.diffusion.dataset import Demonstrations, WindowSampler, load_demonstrations
from policy.diffusion.ema import EMA
from policy.diffusion.model import DiffusionPolicyModel
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.timestep_sampler import make_timestep_sampler
from s2r.core import interrupts
from s2r.core.errors import ConfigError

Evaluator = Callable[[Any, int], dict[str, Any]]


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up to ``cfg.lr`` then cosine decay to 0 at ``cfg.steps``."""
    warm = min(1.0, (step + 1) / max(cfg.warmup_steps, 1))
    prog = min(1.0, step / max(cfg.steps, 1))
    return cfg.lr * warm * 0.5 * (1.0 + math.cos(math.pi * prog))


def resolve_device(device: str | torch.device = "cpu", allow_meta: bool = False) -> torch.device:
    """``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"`` (the first GPU when torch sees one, else
    the CPU) -> the :class:`torch.device` to train on. Raises :class:`ConfigError` naming the
    device when it is not one of those or torch cannot use it. ``allow_meta``: also take torch's
    shape-only ``meta`` device (the device-placement test; it computes no numbers)."""
    name = str(device).strip()
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError):
        raise ConfigError(f"device {device!r}: expected cpu, cuda, cuda:N or auto") from None
    if dev.type not in ("cpu", "cuda") and not (allow_meta and dev.type == "meta"):
        raise ConfigError(f"device {device!r}: expected cpu, cuda, cuda:N or auto")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"device {device!r}: torch {torch.__version__} sees no CUDA GPU here "
                              "(torch.cuda.is_available() is False); use --device cpu, or install a CUDA build of torch")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError(f"device {device!r}: only {torch.cuda.device_count()} CUDA device(s) (0-based)")
    return dev


def _on_cpu(obj: Any) -> Any:
    """``obj`` (nested dicts / lists / tuples of tensors, as state dicts are) with every tensor on the CPU."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: _on_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_on_cpu(v) for v in obj)
    return obj


def device_label(device: torch.device) -> str:
    """A device's name for the record: ``"cpu"``, or ``"cuda:0 (NVIDIA H100 80GB HBM3)"``."""
    if device.type != "cuda":
        return device.type
    i = device.index if device.index is not None else torch.cuda.current_device()
    return f"cuda:{i} ({torch.cuda.get_device_name(i)})"


class Trainer:
    """Holds the model, optimiser, EMA, samplers and generator of one run (``device``: where
    the network trains, :func:`resolve_device`; the data and the generator stay on the CPU)."""

    def __init__(
        self,
        demos: Demonstrations,
        policy_cfg: PolicyConfig,
        train_cfg: TrainConfig,
        out_dir: str | Path,
        normalizers: tuple[Normalizer, Normalizer] | None = None,
        extra: Sequence[CollectedWindows] = (),
        device: str | torch.device = "cpu",
    ) -> None:
        self.device = resolve_device(device, allow_meta=isinstance(device, torch.device))
        policy_cfg.validate()
        train_cfg.validate()
        if demos.states.shape[1] != policy_cfg.state_dim or demos.actions.shape[1] != policy_cfg.action_dim:
            raise ConfigError(
                f"demonstrations {demos.source}: states {demos.states.shape[1]}-D / actions "
                f"{demos.actions.shape[1]}-D, the policy config expects {policy_cfg.state_dim} / {policy_cfg.action_dim}"
            )
        self.demos, self.pcfg, self.tcfg = demos, policy_cfg, train_cfg
        self.out_dir = Path(out_dir)
        torch.manual_seed(train_cfg.seed)
        self.model = DiffusionPolicyModel(policy_cfg)
        self.ema = EMA(self.model, train_cfg.ema_max_decay, train_cfg.ema_power)
        dcfg = policy_cfg.diffusion
        self.tsampler = make_timestep_sampler(
            dcfg.timestep_sampler, self.model.diffusion.num_timesteps,
            self.model.diffusion.schedule.respaced(dcfg.num_inference_steps).timestep_map)
        self.extra = list(extra)
        self.windows = WindowSampler(demos, policy_cfg.T_p, policy_cfg.T_s, policy_cfg.T_a, train_cfg.augment,
                                     extra=self.extra, extra_fraction=train_cfg.extra_fraction,
                                     windows=train_cfg.windows)
        self.gen = torch.Generator().manual_seed(train_cfg.seed)
        seen = None  # every window's states and actions as the model sees them, when needed
        if normalizers is None:
            if policy_cfg.frame == "block":
                # each window in its own frame (turning the scene about the goal centre turns the
                # frame with it, so a turned window's content is the same)
                seen = self._every_window()
                normalizers = tuple(Normalizer.fit(x.reshape(-1, x.shape[-1]).numpy()) for x in seen)
            else:
                norm_states, norm_actions = self.windows.normalizer_data()
                normalizers = (Normalizer.fit(norm_states), Normalizer.fit(norm_actions))
        self.state_norm, self.action_norm = normalizers
        if policy_cfg.relative_states:
            # (a resumed or fine-tuned run loads the saved gain with the weights afterwards)
            states = (seen or self._every_window())[0]
            gain = self.model.fit_relative_gain(self.state_norm.normalize(states))
            self.ema.model.relative_gain.copy_(gain)
        self.sampled = np.zeros(1 + len(self.extra), dtype=np.int64)  # windows drawn per source
        self.init_from: dict[str, Any] | None = None
        self.step = 0
        self.train_seconds = 0.0
        self.history: list[dict[str, Any]] = []
        self.best_score = -1.0
        self.model.to(self.device)
        self.ema.model.to(self.device)
        # made after the move: a move may replace the parameter objects (the optimiser must hold these)
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=train_cfg.lr, weight_decay=train_cfg.weight_decay,
                                     betas=tuple(train_cfg.adam_betas))

    def _in_frame(self, S: torch.Tensor, A: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """World windows (states (B, T_p, S), actions (B, T_p, A)) -> the same in the frame of
        each window's current step, and the frame features (B, 5, or 33 with
        ``goal_condition``) for the condition (``frame = "block"``)."""
        from policy.pushl.block_frame import window_to_frame

        return window_to_frame(S, A, current=self.pcfg.T_s - 1, goal=self.pcfg.goal_condition)[:3]

    def _every_window(self) -> tuple[torch.Tensor, torch.Tensor]:
        """States and actions of every training window, as the model sees them (in their
        frame with ``frame = "block"``)."""
        S, A = self.windows.get(torch.arange(len(self.windows)))[:2]
        return self._in_frame(S, A)[:2] if self.pcfg.frame == "block" else (S, A)

    # ---- one step --------------------------------------------------------------------
    def draw_batch(self) -> dict[str, torch.Tensor | None]:
        """One batch as the loss takes it, drawn on the CPU from the run's generator (the
        stream is the same on any device): normalised states and actions (in each window's
        frame with ``frame = "block"``), ``valid`` steps, the frame features, timesteps and
        their importance weights, the noise and the input-perturbation xi (None when off)."""
        cfg = self.tcfg
        which, S, A, V = self.windows.sample_indexed(cfg.batch_size, self.gen)
        self.sampled += np.bincount(self.windows.source_of(which.numpy()), minlength=len(self.sampled))
        frame = None
        if self.pcfg.frame == "block":
            S, A, frame = self._in_frame(S, A)
        Sn, An = self.state_norm.normalize(S), self.action_norm.normalize(A)
        t, w = self.tsampler.sample(cfg.batch_size, self.gen)
        x = Sn if self.pcfg.uses_states else An
        noise = torch.randn(x.shape, generator=self.gen)
        # input-perturbation xi: drawn only when on, so runs without it keep their random stream
        xi = torch.randn(x.shape, generator=self.gen) if self.pcfg.diffusion.input_perturbation > 0 else None
        return {"states": Sn, "actions": An, "valid": V, "frame": frame, "t": t, "weights": w, "noise": noise, "xi": xi}

    def optimise(self, batch: dict[str, torch.Tensor | None]) -> dict[str, torch.Tensor]:
        """One optimiser and EMA step on ``batch`` (:meth:`draw_batch`), on the run's device;
        returns the loss terms there (per sample, detached) and the batch's total loss, ``total``."""
        dev = self.device
        b = {k: (v.to(dev, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
        self.model.train()
        terms = self.model.compute_losses(b["states"], b["actions"], b["t"], b["noise"], b["valid"], b["xi"], b["frame"])
        loss = self.model.total_loss(terms, b["weights"])
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        cfg = self.tcfg
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
        for g in self.opt.param_groups:
            g["lr"] = lr_at(self.step, cfg)
        self.opt.step()
        self.ema.update(self.model)
        return {**{k: v.detach() for k, v in terms.items()}, "total": loss.detach()}

    def train_step(self) -> dict[str, float]:
        batch = self.draw_batch()
        terms = self.optimise(batch)
        self.tsampler.update(batch["t"], terms["loss"].cpu())
        self.step += 1
        w = batch["weights"]
        # mse / vb weighted by the importance weights: estimates of their uniform-t means
        out = {
            "loss": float(terms["total"]),
            "mse": float((terms["mse"].cpu() * w).mean()),
            "vb": float((terms["vb"].cpu() * w).mean()),
        }
        if "inv" in terms:
            out["inv"] = float(terms["inv"].mean())
        return out

    # ---- checkpoints -----------------------------------------------------------------
    def payload(self, slim: bool = False) -> dict[str, Any]:
        p: dict[str, Any] = {
            "policy_config": to_dict(self.pcfg),
            "train_config": to_dict(self.tcfg),
            "normalizers": {"state": self.state_norm.state_dict(), "action": self.action_norm.state_dict()},
            "ema": _on_cpu(self.ema.state_dict()),
            "step": self.step,
            "device": device_label(self.device),
            "train_seconds": self.train_seconds,
            "dataset": {
                "fingerprint": self.demos.fingerprint,
                "path": self.demos.source,
                "episodes": self.demos.num_episodes,
                "samples": int(len(self.demos.states)),
                "extra": [self._extra_summary(x) for x in self.extra],
                "windows": {"demos": self.windows.n_demo, "extra": list(self.windows.extra_counts)},
                "sampled": self.sampled.tolist(),
                "mixing": (f"{self.tcfg.extra_fraction:g} of each batch from the extra windows" if self.tcfg.extra_fraction
                           and self.extra else "uniform over all windows"),
            },
            "history": list(self.history),
            "best_score": self.best_score,
        }
        if self.init_from is not None:
            p["init_from"] = self.init_from
        if not slim:
            ts = {k: torch.as_tensor(v) for k, v in self.tsampler.state_dict().items()}
            p.update(
                model=_on_cpu(self.model.state_dict()),
                optimizer=_on_cpu(self.opt.state_dict()),
                timestep_sampler=ts,
                rng=self.gen.get_state(),
            )
        return p

    def _extra_summary(self, x: CollectedWindows) -> dict[str, Any]:
        """A collected file's record, with the fraction of its state entries the normaliser
        maps outside [-1, 1] (states the demonstrations never showed), measured as the model
        sees them: in each window's block frame with ``frame = "block"`` (the normaliser's
        frame there), else in the world frame."""
        if not len(x):
            return {**x.summary(), "outside_normalizer": 0.0}
        S = torch.as_tensor(x.states)
        if self.pcfg.frame == "block":
            S = self._in_frame(S, torch.as_tensor(x.actions))[0]
        n = self.state_norm.normalize(S[torch.as_tensor(x.valid)]).numpy()
        return {**x.summary(), "outside_normalizer": float(np.mean(np.abs(n) > 1.0 + 1e-6))}

    def init_weights(self, data: dict[str, Any], path: str | Path) -> None:
        """Start from checkpoint ``data``'s weights (raw, else its EMA weights) and EMA (its
        update count included); optimiser, step and schedule start afresh."""
        self.model.load_state_dict(data["model"] if isinstance(data.get("model"), dict) else data["ema"]["model"])
        self.ema.load_state_dict(data["ema"])
        self.init_from = {"path": str(path), "sha256": file_sha256(path), "step": int(data.get("step", 0)),
                          "dataset": data.get("dataset")}

    def save(self, path: str | Path, slim: bool = False) -> Path:
        return save_checkpoint(path, self.payload(slim))

    def load_state(self, data: dict[str, Any]) -> None:
        self.model.load_state_dict(data["model"])
        self.ema.load_state_dict(data["ema"])
        self.opt.load_state_dict(data["optimizer"])
        self.tsampler.load_state_dict({k: v.numpy() for k, v in data.get("timestep_sampler", {}).items()})
        self.gen.set_state(data["rng"])
        self.step = int(data["step"])
        self.train_seconds = float(data.get("train_seconds", 0.0))
        self.history = list(data.get("history", []))
        self.best_score = float(data.get("best_score", -1.0))
        sampled = (data.get("dataset") or {}).get("sampled")
        if sampled is not None and len(sampled) == len(self.sampled):
            self.sampled = np.asarray(sampled, dtype=np.int64)
        self.init_from = data.get("init_from")

    # ---- loop ------------------------------------------------------------------------
    def ema_policy(self) -> Any:
        from policy.diffusion.runtime import DiffusionPolicy

        import copy

        # the closed loop plans on the CPU: a copy of the EMA network there when training elsewhere
        net = self.ema.model if self.device.type == "cpu" else copy.deepcopy(self.ema.model).cpu()
        return DiffusionPolicy(net, self.state_norm, self.action_norm, num_threads=None)

    def run(
        self,
        evaluator: Evaluator | None = None,
        progress: bool = True,
        log_file: Path | None = None,
        stop_at: int | None = None,
        max_minutes: float | None = None,
    ) -> None:
        """Train up to ``cfg.steps`` (the learning-rate schedule's length); ``stop_at`` /
        ``max_minutes`` end this run earlier (last.pt is written, a resume goes on)."""
        cfg = self.tcfg
        end = min(cfg.steps, stop_at) if stop_at is not None else cfg.steps
        t_start = time.perf_counter()
        torch.set_num_threads(max(1, cfg.num_threads))
        self.out_dir.mkdir(parents=True, exist_ok=True)
        log_file = log_file or self.out_dir / "train_log.jsonl"
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=cfg.steps, initial=self.step, desc=f"train {self.pcfg.variant}", file=sys.stderr, unit="step")
        acc: dict[str, list[float]] = {}
        t_last = time.perf_counter()
        with open(log_file, "a", encoding="utf-8") as log:
            while self.step < end:
                interrupts.check()
                if max_minutes is not None and time.perf_counter() - t_start > 60.0 * max_minutes:
                    self.save(self.out_dir / "last.pt")
                    break
                m = self.train_step()
                now = time.perf_counter()
                self.train_seconds += now - t_last
                t_last = now
                for k, v in m.items():
                    acc.setdefault(k, []).append(v)
                if bar is not None:
                    bar.update(1)
                if self.step % cfg.log_every == 0 or self.step == cfg.steps:
                    rec = {"step": self.step, "lr": lr_at(self.step - 1, cfg), "train_seconds": round(self.train_seconds, 2)}
                    rec.update({k: float(np.mean(v)) for k, v in acc.items()})
                    acc = {}
                    log.write(json.dumps(rec) + "\n")
                    log.flush()
                    if bar is not None:
                        bar.set_postfix({k: f"{rec[k]:.4f}" for k in ("loss", "mse", "inv") if k in rec})
                if cfg.eval_every and evaluator is not None and self.step % cfg.eval_every == 0:
                    t_e = time.perf_counter()
                    res = evaluator(self.ema_policy(), self.step)
                    rec = {"step": self.step, "eval": {k: res.get(k) for k in ("success_rate", "mean_score", "inference_ms_median")}}
                    self.history.append(rec)
                    log.write(json.dumps(rec) + "\n")
                    log.flush()
                    score = float(res.get("success_rate", 0.0)) + 0.01 * float(res.get("mean_score", 0.0))
                    if score > self.best_score:
                        self.best_score = score
                        self.save(self.out_dir / "best.pt", slim=True)
                    t_last += time.perf_counter() - t_e  # evaluation time is not training time
                if cfg.snapshot_every and self.step % cfg.snapshot_every == 0:
                    self.save(self.out_dir / f"ema_{self.step:07d}.pt", slim=True)
                if self.step % cfg.checkpoint_every == 0 or self.step == end:
                    self.save(self.out_dir / "last.pt")
        if bar is not None:
            bar.close()


def check_extra_fingerprints(ckpt: dict[str, Any], extras: Sequence[CollectedWindows], ckpt_path: str | Path) -> None:
    """Raise :class:`ConfigError` unless ``extras`` are the collected files the checkpoint was
    trained on (same fingerprints, same order)."""
    have = [x.get("fingerprint") for x in (ckpt.get("dataset") or {}).get("extra", [])]
    given = [x.fingerprint for x in extras]
    if have != given:
        raise ConfigError(
            f"policy checkpoint {ckpt_path} was trained with {len(have)} extra file(s) (--extra-data, then "
            f"--extra-demos), given {len(given)} "
            f"{'that differ' if len(have) == len(given) else ''}".rstrip()
            + ": --resume needs the same files in the same order; to train on grown data, fine-tune into a new "
            "--out folder with --init CKPT"
        )


def make_periodic_evaluator(cfg: TrainConfig) -> Evaluator | None:
    """A few episodes on seeds ``eval_seed_start...`` (not the test seeds), or None if the
    Push-L environment is not importable."""
    try:
        import policy.pushl.evaluate  # noqa: F401
    except ImportError:
        return None
    from policy.diffusion.evaluation import evaluate_with_latency

    seeds = list(range(cfg.eval_seed_start, cfg.eval_seed_start + cfg.eval_episodes))

    def _eval(policy: Any, step: int) -> dict[str, Any]:
        return evaluate_with_latency(policy, seeds, max_steps=cfg.eval_max_steps)

    return _eval


#: Policy settings that only shape the loss or set the default sampling: a resumed run may
#: change them (``"sub.field"`` = a field of a nested config).
RESUMABLE_POLICY_KEYS: tuple[str, ...] = (
    "pusher_loss_weight", "diffusion.input_perturbation", "diffusion.vlb_weight", "diffusion.t0_term",
    "diffusion.t0_bin_width", "diffusion.sampler", "diffusion.num_inference_steps",
    "diffusion.init_noise_temperature", "diffusion.ddim_eta",
)
#: Training settings a ``--resume`` may change (bookkeeping only; ``steps`` and
#: ``batch_size`` are arguments of their own). Others must match the checkpoint.
RESUMABLE_TRAIN_KEYS: tuple[str, ...] = (
    "num_threads", "checkpoint_every", "snapshot_every", "eval_every", "eval_episodes", "log_every",
)


def train(
    data: str | Path,
    variant: str,
    out_dir: str | Path,
    steps: int | None = None,
    batch_size: int | None = None,
    resume: bool = False,
    policy_overrides: dict[str, Any] | None = None,
    train_overrides: dict[str, Any] | None = None,
    evaluator: Evaluator | None | str = "auto",
    progress: bool = True,
    stop_at: int | None = None,
    max_minutes: float | None = None,
    extra_data: Sequence[str | Path] = (),
    init: str | Path | None = None,
    extra_demos: Sequence[str | Path] = (),
    device: str = "cpu",
) -> Trainer:
    """Train (or resume, or fine-tune) one variant on a demonstration file (plus collected
    windows ``extra_data``, and the windows of other demonstration files ``extra_demos``, drawn
    as extra windows after them: :func:`policy.diffusion.collected.windows_from_demonstrations`,
    with the run's ``windows`` setting); returns the finished trainer.

    ``policy_overrides`` keys are PolicyConfig fields or ``"sub.field"`` (e.g.
    ``"diffusion.input_perturbation"``: one field of a nested config).
    ``out_dir/last.pt`` holds the full state; with ``resume`` it is loaded (its configs win,
    except ``steps`` / ``batch_size``, the training-only policy settings
    :data:`RESUMABLE_POLICY_KEYS` and the bookkeeping settings :data:`RESUMABLE_TRAIN_KEYS`
    given here; any other setting given with a different value is refused) and the dataset
    fingerprints (demonstrations and every extra file, in order) must match.

    ``init``: fine-tune, a new run in ``out_dir`` from that checkpoint's weights, EMA,
    normalisers and configs (the network cannot change: only :data:`RESUMABLE_POLICY_KEYS`;
    every training setting may), fresh optimiser and schedule over ``steps``; any data.

    ``device``: where the network trains (:func:`resolve_device`; checked before any data is
    read); a resumed run may change it.
    """
    dev = resolve_device(device)
    out_dir = Path(out_dir)
    if init is not None and resume:
        raise ConfigError("--init starts a new fine-tuning run and --resume continues OUT/last.pt: give one of them "
                          "(a fine-tuning run is resumed with --resume alone)")
    demos = load_demonstrations(data)
    last = out_dir / "last.pt"
    ckpt = None
    init_ckpt = None
    if init is not None:
        init_ckpt = load_checkpoint(init)
        if last.is_file():
            raise ConfigError(f"{last} exists: --init starts a new run; choose another --out folder "
                              "(or --resume without --init to continue that run)")
    if resume and not last.is_file():
        raise ConfigError(f"--resume: {last} does not exist (nothing to continue); drop --resume to start a new run")
    if resume:
        ckpt = load_checkpoint(last)
        missing = [k for k in ("model", "optimizer", "rng", "step", "train_config") if k not in ckpt]
        if missing:
            raise ConfigError(f"{last}: cannot be resumed: it lacks {', '.join(missing)} (an exported checkpoint?)")
        check_fingerprint(ckpt, demos.fingerprint, last, data)
    src = ckpt if ckpt is not None else init_ckpt
    src_path = last if ckpt is not None else init
    if src is not None:
        pcfg = policy_config_from_dict(src["policy_config"])
        flag = "--resume" if ckpt is not None else "--init"
        if pcfg.variant != variant:
            raise ConfigError(f"{src_path}: trained variant {pcfg.variant!r}, --variant says {variant!r}")
        tcfg = train_config_from_dict(src.get("train_config") or {})
        over = dict(policy_overrides or {})
        saved, asked = to_dict(pcfg), to_dict(with_overrides(pcfg, over))
        fixed = sorted(k for k in over if k not in RESUMABLE_POLICY_KEYS and lookup(asked, k) != lookup(saved, k))
        if fixed:
            raise ConfigError(
                f"{src_path}: {flag} keeps the network of the checkpoint; {', '.join(fixed)} cannot change "
                f"(only {', '.join(RESUMABLE_POLICY_KEYS)} can)"
            )
        pcfg = with_overrides(pcfg, over)
        pcfg.validate()
        t_over = dict(train_overrides or {})
        t_saved = to_dict(tcfg)
        t_fixed = sorted(k for k in t_over if k not in RESUMABLE_TRAIN_KEYS and t_over[k] != t_saved.get(k))
        if t_fixed and ckpt is not None:
            raise ConfigError(
                f"{last}: --resume continues the checkpoint's optimisation; "
                + ", ".join(f"{k} = {t_saved.get(k)!r} (asked {t_over[k]!r})" for k in t_fixed)
                + f" cannot change (only {', '.join(RESUMABLE_TRAIN_KEYS)}, steps and batch size can)"
            )
        tcfg = replace(tcfg, **t_over)
    else:
        if not resume and last.is_file():
            raise ConfigError(f"{last} exists: pass --resume to continue it, or choose another --out folder")
        pcfg = with_overrides(PolicyConfig(variant=variant), policy_overrides or {})
        tcfg = replace(TrainConfig(), **(train_overrides or {}))
    extras = [load_collected(p, T_p=pcfg.T_p, T_s=pcfg.T_s) for p in extra_data]
    extras += [windows_from_demonstrations(p, T_p=pcfg.T_p, T_s=pcfg.T_s, T_a=pcfg.T_a, windows=tcfg.windows)
               for p in extra_demos]
    if ckpt is not None:
        check_extra_fingerprints(ckpt, extras, last)
    if steps is not None:
        tcfg.steps = int(steps)
    if batch_size is not None:
        tcfg.batch_size = int(batch_size)
    norms = None
    if src is not None:
        norms = (
            Normalizer.from_state_dict(src["normalizers"]["state"]),
            Normalizer.from_state_dict(src["normalizers"]["action"]),
        )
    trainer = Trainer(demos, pcfg, tcfg, out_dir, norms, extras, device=dev)
    if ckpt is not None:
        trainer.load_state(ckpt)
    elif init_ckpt is not None:
        trainer.init_weights(init_ckpt, init)
    if evaluator == "auto":
        evaluator = make_periodic_evaluator(tcfg) if tcfg.eval_every else None
    trainer.run(evaluator if callable(evaluator) else None, progress=progress, stop_at=stop_at, max_minutes=max_minutes)
    return trainer
