"""Timestep samplers for training: uniform, loss-aware importance sampling, and the
inference steps.

The loss-aware sampler (improved DDPM's "loss second moment" resampler) keeps the last
``history`` losses of every timestep; once every timestep has a full history it draws t
with p_t proportional to sqrt(E[L_t^2]) (mixed with ``uniform_prob`` of the uniform law),
and returns importance weights 1 / (T p_t) so the weighted loss stays unbiased.

The inference-steps sampler draws t uniformly from the training timesteps that the
default respaced sampler evaluates the network at (8 DDIM steps of T = 100: 0, 14, 28, 42,
57, 71, 85, 99) and weights every draw 1: a deliberately biased objective that spends the
whole training on the points a plan visits (the loss-aware sampler gives t = 99, where
every plan starts, 0.5% of the draws on the Push-L demonstrations; this one 12.5%). A
checkpoint trained so is asked at other timesteps only if it is sampled with another
``--inference-steps`` or ``--sampler ddpm``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from policy.diffusion.config import TIMESTEP_SAMPLERS


class UniformSampler:
    def __init__(self, num_timesteps: int) -> None:
        self.num_timesteps = num_timesteps

    def weights(self) -> np.ndarray:
        return np.full(self.num_timesteps, 1.0 / self.num_timesteps)

    def sample(self, batch: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(t (B,) long, importance weights (B,) float)."""
        p = torch.as_tensor(self.weights(), dtype=torch.float64)
        t = torch.multinomial(p, batch, replacement=True, generator=generator)
        w = 1.0 / (self.num_timesteps * p[t])
        return t, w.float()

    def update(self, t: torch.Tensor, losses: torch.Tensor) -> None:
        """Record per-sample losses (no-op for the uniform sampler)."""

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        pass


class LossAwareSampler(UniformSampler):
    def __init__(self, num_timesteps: int, history: int = 10, uniform_prob: float = 0.001) -> None:
        super().__init__(num_timesteps)
        self.history = history
        self.uniform_prob = uniform_prob
        self.losses = np.zeros((num_timesteps, history), dtype=np.float64)
        self.counts = np.zeros(num_timesteps, dtype=np.int64)

    @property
    def warmed_up(self) -> bool:
        return bool((self.counts == self.history).all())

    def weights(self) -> np.ndarray:
        if not self.warmed_up:
            return super().weights()
        w = np.sqrt(np.mean(self.losses**2, axis=-1))
        w = w / w.sum()
        return w * (1.0 - self.uniform_prob) + self.uniform_prob / self.num_timesteps

    def update(self, t: torch.Tensor, losses: torch.Tensor) -> None:
        for ti, li in zip(t.tolist(), losses.detach().double().tolist()):
            if self.counts[ti] == self.history:
                self.losses[ti, :-1] = self.losses[ti, 1:]
                self.losses[ti, -1] = li
            else:
                self.losses[ti, self.counts[ti]] = li
                self.counts[ti] += 1

    def state_dict(self) -> dict[str, Any]:
        return {"losses": self.losses.copy(), "counts": self.counts.copy()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        if d:
            self.losses = np.asarray(d["losses"], dtype=np.float64).copy()
            self.counts = np.asarray(d["counts"], dtype=np.int64).copy()


class InferenceStepsSampler(UniformSampler):
    """t uniform over ``timesteps`` (the respaced sampler's training timesteps), weight 1."""

    def __init__(self, num_timesteps: int, timesteps: np.ndarray) -> None:
        super().__init__(num_timesteps)
        ts = np.unique(np.asarray(timesteps, dtype=np.int64))
        if ts.size == 0 or ts.min() < 0 or ts.max() >= num_timesteps:
            raise ValueError(f"InferenceStepsSampler: timesteps must lie in [0, {num_timesteps - 1}], got {ts}")
        self.timesteps = ts

    def weights(self) -> np.ndarray:
        p = np.zeros(self.num_timesteps)
        p[self.timesteps] = 1.0 / self.timesteps.size
        return p

    def sample(self, batch: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        idx = torch.randint(0, self.timesteps.size, (batch,), generator=generator)
        return torch.as_tensor(self.timesteps)[idx], torch.ones(batch)


def make_timestep_sampler(name: str, num_timesteps: int, inference_timesteps: np.ndarray | None = None) -> UniformSampler:
    """The sampler called ``name``; ``inference-steps`` needs ``inference_timesteps``, the
    training timesteps the default respaced sampler visits."""
    if name == "uniform":
        return UniformSampler(num_timesteps)
    if name == "loss-aware":
        return LossAwareSampler(num_timesteps)
    if name == "inference-steps" and inference_timesteps is not None:
        return InferenceStepsSampler(num_timesteps, inference_timesteps)
    from s2r.core.errors import ConfigError

    raise ConfigError(f"timestep_sampler {name!r}: expected one of {', '.join(TIMESTEP_SAMPLERS)} "
                      "(inference-steps with the sampler's timesteps)")
