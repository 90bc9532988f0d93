"""Run a trained policy in closed loop: the Push-L ``Policy`` protocol (``reset`` / ``act``).

The policy keeps the last ``T_s`` observations (the first one repeated right after a
reset), plans every ``T_a`` steps and returns the next planned pusher target (u, v) in sim
units. Inference runs the EMA weights.
"""

from __future__ import annotations

import dataclasses
import sys
import time
import warnings
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policy.diffusion.checkpoint import load_checkpoint
from policy.diffusion.config import PolicyConfig, policy_config_from_dict, with_sampling
from policy.diffusion.model import DiffusionPolicyModel
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.precision import at_precision, native_bf16
from s2r.core.errors import ConfigError


class DiffusionPolicy:
    """Closed-loop wrapper of a :class:`DiffusionPolicyModel`.

    Args:
        model: trained model (evaluation mode is set here).
        state_norm, action_norm: the training normalisers.
        readout: ``"inverse"``, ``"pusher"`` or ``"action"``; None = the variant's own.
        sampler, num_steps, temperature: sampling overrides (None = the config's).
        seed: seed of the sampling noise; :meth:`reset` re-seeds (``seed`` or the given one).
        trace: run a TorchScript-traced, frozen copy of the U-Net (same numbers, ~2-3x less
            Python overhead at batch 1 on CPU).
        num_threads: set torch's (process-wide) thread count; None leaves it alone.
        action_steps: actions executed per plan (the plan's length); None = the config's
            ``T_a``. The prediction horizon must reach the last one (see
            :meth:`PolicyConfig.validate`), else :class:`s2r.core.errors.ConfigError`. An override
            replaces ``model.cfg`` (the model is this policy's from then on).
    """

    #: ``act`` reads only the observation: the closed loop builds no simulator for it
    #: (:func:`policy.pushl.policy.uses_env`).
    uses_env = False

    def __init__(
        self,
        model: DiffusionPolicyModel,
        state_norm: Normalizer,
        action_norm: Normalizer,
        readout: str | None = None,
        sampler: str | None = None,
        num_steps: int | None = None,
        temperature: float | None = None,
        seed: int = 0,
        trace: bool = True,
        num_threads: int | None = 1,
        action_steps: int | None = None,
    ) -> None:
        if num_threads:
            # batch-1 inference gains nothing from threads; on a shared CPU two threads ran ~10x slower
            torch.set_num_threads(num_threads)
        if action_steps is not None and action_steps != model.cfg.T_a:
            cfg = dataclasses.replace(model.cfg, T_a=int(action_steps))
            try:
                cfg.validate()
            except ConfigError as exc:
                raise ConfigError(f"action steps {action_steps}: {exc}") from None
            model.cfg = cfg
        if model.cfg.diffusion.precision != "fp32" and not native_bf16():
            print(f"{self.__class__.__name__}: diffusion.precision {model.cfg.diffusion.precision}: this CPU has no "
                  "native bfloat16 (AVX512-BF16 or AMX), where it runs slower than fp32: planning in fp32",
                  file=sys.stderr)
            model.cfg = dataclasses.replace(model.cfg, diffusion=dataclasses.replace(model.cfg.diffusion,
                                                                                     precision="fp32"))
        self.model = model.eval()
        self.trace = trace
        self._net: Any = None
        self.cfg: PolicyConfig = model.cfg
        self.state_norm = state_norm
        self.action_norm = action_norm
        self.readout = readout
        self.sample_kw = {"sampler": sampler, "num_steps": num_steps, "temperature": temperature}
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)
        self.history: deque[np.ndarray] = deque(maxlen=self.cfg.T_s)
        self.queue: list[np.ndarray] = []
        self.latencies_ms: list[float] = []
        self.name = f"diffusion-{self.cfg.variant}" + (f"[{readout}]" if readout else "")
        self._traced()  # trace now, so the first act() is not slower than the others

    def reset(self, seed: int | None = None) -> None:
        """Forget the history and the plan; re-seed the sampling noise."""
        self.history.clear()
        self.queue = []
        self.generator.manual_seed(self.seed if seed is None else int(seed))

    def prime(self, observations: Any) -> None:
        """Start a takeover: forget the plan and set the history to the observations (k, 30)
        seen before the current one, oldest first, sim units (the last ``T_s - 1`` are kept;
        fewer are padded with the oldest, as at an episode's start). The next :meth:`act`
        appends the current observation and plans."""
        obs = np.asarray(observations, dtype=np.float32).reshape(-1, self.cfg.state_dim)
        self.history.clear()
        self.queue = []
        need = self.cfg.T_s - 1
        if need and len(obs):
            kept = list(obs[-need:])
            for o in [kept[0]] * (need - len(kept)) + kept:
                self.history.append(o)

    def act(self, obs: Any, env: Any = None) -> np.ndarray:
        """Observation (30,) in sim units -> pusher target (u, v) in sim units."""
        o = np.asarray(obs, dtype=np.float32).reshape(-1)
        if o.shape[0] != self.cfg.state_dim:
            from s2r.core.errors import S2RError

            raise S2RError(f"policy expects observations of length {self.cfg.state_dim}, got {o.shape[0]}")
        if not self.history:
            for _ in range(self.cfg.T_s - 1):
                self.history.append(o)
        self.history.append(o)
        if not self.queue:
            t0 = time.perf_counter()
            self.queue = list(self.plan(np.stack(self.history)))
            self.latencies_ms.append((time.perf_counter() - t0) * 1000.0)
        return self.queue.pop(0).astype(np.float64)

    def _traced(self) -> Any:
        if not self.trace:
            return None
        if self._net is None:
            self._net = traced_unet(self.cfg, self.model.unet)
        return self._net

    def plan(self, obs_window: np.ndarray) -> np.ndarray:
        """(T_s, S) observations -> (T_a, A) actions, sim units."""
        net = self._traced()
        with torch.inference_mode():
            acts = self.model.plan_actions(
                torch.as_tensor(obs_window, dtype=torch.float32)[None],
                self.state_norm,
                self.action_norm,
                self.generator,
                readout=self.readout,
                net=net,
                **self.sample_kw,
            )
        return acts[0].numpy()


def traced_unet(cfg: PolicyConfig, net: torch.nn.Module) -> Any:
    """The TorchScript-traced, frozen copy of ``net`` (the U-Net of a model with config ``cfg``,
    or a module with its call signature: noisy sequence (B, T_p, C), step (B,)[, condition
    (B, cond_dim)]) that :class:`DiffusionPolicy` plans with, at the config's
    ``diffusion.precision`` (:func:`policy.diffusion.precision.at_precision`): traced at batch 1,
    callable at any batch, the same numbers with ~2-3x less Python overhead at batch 1 on CPU.
    Runs it three times first (the TorchScript executor optimises during its first runs)."""
    ex = [torch.zeros(1, cfg.T_p, cfg.state_dim if cfg.uses_states else cfg.action_dim), torch.zeros(1, dtype=torch.long)]
    if cfg.obs_global_cond:
        ex.append(torch.zeros(1, cfg.cond_dim))
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TorchScript deprecation / tracer notes
        traced = torch.jit.freeze(torch.jit.trace(at_precision(net.eval(), cfg.diffusion.precision), tuple(ex)))
        for _ in range(3):
            traced(*ex)
    return traced


def sampled_config(data: dict[str, Any], diffusion: dict[str, Any] | None = None) -> PolicyConfig:
    """The :class:`PolicyConfig` of a loaded checkpoint with the inference overrides
    ``diffusion`` (:func:`policy.diffusion.config.with_sampling` keywords), validated as a
    whole (:class:`ConfigError` names the first bad field: a value out of range, or a
    setting the variant cannot take, such as candidates for dp)."""
    cfg = policy_config_from_dict(data["policy_config"])
    if diffusion:
        cfg.diffusion = with_sampling(cfg.diffusion, **diffusion)
    cfg.validate()
    return cfg


def model_from_checkpoint(
    data: dict[str, Any], weights: str = "ema", diffusion: dict[str, Any] | None = None
) -> tuple[DiffusionPolicyModel, Normalizer, Normalizer]:
    """Build the model of a loaded checkpoint with its ``"ema"`` (default) or raw ``"model"`` weights.

    ``diffusion``: inference overrides of its :class:`DiffusionConfig` (keywords of
    :func:`policy.diffusion.config.with_sampling`: ``sampler``, ``num_steps``,
    ``temperature``, ``eta``; validated, :class:`ConfigError` when out of range).
    A config written before a field existed gets that field's default (today's behaviour)."""
    model = DiffusionPolicyModel(sampled_config(data, diffusion))
    state = data["ema"]["model"] if weights == "ema" else data["model"]
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        from s2r.core.errors import ConfigError

        first = str(exc).splitlines()[1].strip() if len(str(exc).splitlines()) > 1 else str(exc)
        raise ConfigError(
            f"policy checkpoint: its weights do not fit the network its config describes "
            f"(written by an older version of policy.diffusion?): {first[:300]}"
        ) from exc
    norms = data["normalizers"]
    return model.eval(), Normalizer.from_state_dict(norms["state"]), Normalizer.from_state_dict(norms["action"])


def load_policy_from_checkpoint(path: str | Path, **overrides: Any) -> DiffusionPolicy:
    """A ready :class:`DiffusionPolicy` from a checkpoint file (EMA weights).

    ``overrides``: ``readout``, ``sampler``, ``num_steps``, ``temperature``, ``seed``,
    ``action_steps``, ``diffusion`` (a dict of :func:`policy.diffusion.config.with_sampling`
    keywords that replaces the checkpoint's sampling settings, ``eta`` included).
    """
    data = load_checkpoint(path)
    model, sn, an = model_from_checkpoint(data, diffusion=overrides.pop("diffusion", None))
    return DiffusionPolicy(model, sn, an, **overrides)
