"""Noise schedules of the forward process and their respacing for fast sampling.

A :class:`NoiseSchedule` holds, for its K steps, the cumulative products alpha_bar and
every derived coefficient of q(x_t | x_0) and the posterior q(x_{t-1} | x_t, x_0).
``timestep_map[k]`` is the training timestep that the network sees at step k (identity for
the training schedule; a subset after :meth:`respaced`).
"""

from __future__ import annotations

import math

import numpy as np
import torch


def cosine_alphas_cumprod(T: int, s: float = 0.008) -> np.ndarray:
    """alpha_bar(t) = f(t) / f(0), f(t) = cos(((t / T) + s) / (1 + s) * pi / 2)^2 (improved DDPM),
    with betas clipped to <= 0.999; returns alpha_bar_1..alpha_bar_T (T,)."""
    f = lambda t: math.cos((t / T + s) / (1 + s) * math.pi / 2) ** 2  # noqa: E731
    betas = np.array([min(1 - f(i + 1) / f(i), 0.999) for i in range(T)], dtype=np.float64)
    return np.cumprod(1.0 - betas)


def linear_alphas_cumprod(T: int, beta_start: float = 1e-4, beta_end: float = 0.02) -> np.ndarray:
    """Linear betas (DDPM), scaled to T steps like improved DDPM."""
    k = 1000.0 / T
    return np.cumprod(1.0 - np.linspace(beta_start * k, beta_end * k, T, dtype=np.float64))


class NoiseSchedule:
    """Coefficients of a K-step diffusion defined by its alpha_bar sequence (K,)."""

    def __init__(self, alphas_cumprod: np.ndarray, timestep_map: np.ndarray | None = None) -> None:
        ac = np.asarray(alphas_cumprod, dtype=np.float64)
        self.num_steps = len(ac)
        self.timestep_map = np.arange(self.num_steps) if timestep_map is None else np.asarray(timestep_map)
        ac_prev = np.append(1.0, ac[:-1])
        betas = 1.0 - ac / ac_prev
        self.alphas_cumprod_np = ac
        post_var = betas * (1.0 - ac_prev) / (1.0 - ac)
        # log of the posterior variance, clipped at step 0 where it is 0
        post_log_var = np.log(np.append(post_var[1] if len(post_var) > 1 else betas[0], post_var[1:]))
        t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
        self.betas = t(betas)
        self.alphas_cumprod = t(ac)
        self.alphas_cumprod_prev = t(ac_prev)
        self.sqrt_ac = t(np.sqrt(ac))
        self.sqrt_one_minus_ac = t(np.sqrt(1.0 - ac))
        self.sqrt_recip_ac = t(np.sqrt(1.0 / ac))
        self.sqrt_recipm1_ac = t(np.sqrt(1.0 / ac - 1.0))
        self.posterior_variance = t(post_var)
        self.posterior_log_variance = t(post_log_var)
        self.log_betas = t(np.log(betas))
        self.posterior_mean_coef1 = t(betas * np.sqrt(ac_prev) / (1.0 - ac))
        self.posterior_mean_coef2 = t((1.0 - ac_prev) * np.sqrt(1.0 - betas) / (1.0 - ac))
        self.model_timesteps = torch.as_tensor(self.timestep_map, dtype=torch.long)
        self._respaced: dict[int, NoiseSchedule] = {}  # built once per step count (every planning call asks)

    @classmethod
    def make(cls, name: str, T: int) -> "NoiseSchedule":
        if name == "cosine":
            return cls(cosine_alphas_cumprod(T))
        if name == "linear":
            return cls(linear_alphas_cumprod(T))
        from s2r.core.errors import ConfigError

        raise ConfigError(f"beta_schedule {name!r}: expected 'cosine' or 'linear'")

    def respaced(self, num_steps: int) -> "NoiseSchedule":
        """A ``num_steps``-step schedule on evenly spaced training timesteps (improved DDPM
        respacing: new betas from the kept alpha_bar values). Both ends are kept; a one-step
        schedule keeps the last training step (it starts from noise and lands on x_0 in one
        step, rather than treating noise as the almost clean t = 0)."""
        if num_steps >= self.num_steps:
            return self
        if num_steps < 1:
            raise ValueError("respaced: num_steps must be >= 1")
        if num_steps not in self._respaced:
            if num_steps == 1:
                keep = np.array([self.num_steps - 1])
            else:
                keep = np.unique(np.round(np.linspace(0, self.num_steps - 1, num_steps)).astype(int))
            self._respaced[num_steps] = NoiseSchedule(self.alphas_cumprod_np[keep], self.timestep_map[keep])
        return self._respaced[num_steps]


def extract(coef: torch.Tensor, t: torch.Tensor, ndim: int) -> torch.Tensor:
    """coef[t] reshaped to broadcast over a tensor of ``ndim`` dims (B, 1, 1...)."""
    return coef.to(t.device)[t].reshape(-1, *([1] * (ndim - 1)))
