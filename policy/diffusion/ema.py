"""Exponential moving average of model weights with a warm-up of the decay."""

from __future__ import annotations

import copy
import math
from typing import Any

import torch
from torch import nn


def ema_decay(num_updates: int, max_decay: float, power: float = 0.0) -> float:
    """Decay of the EMA update after ``num_updates`` earlier updates (the one formula).

    * ``power == 0`` (the project's original warm-up): ``min(max_decay, (1 + n) / (10 + n))``.
    * ``power > 0`` (Diffusion Policy / diffusers ``EMAModel`` with ``inv_gamma = 1``):
      ``min(max_decay, 1 - (1 + n)^-power)``; 0 at n = 0 (the first update copies the
      weights). Diffusion Policy's ``EMAModel`` evaluates the same expression at
      ``n - 1`` (its first two updates copy), a one-update shift.

    Args:
        num_updates: updates already applied (n >= 0).
        max_decay: cap in [0, 1).
        power: warm-up power (>= 0; 0.75 in Diffusion Policy, 2/3 its default).
    """
    if num_updates < 0:
        raise ValueError(f"ema_decay: num_updates = {num_updates} must be >= 0")
    if not (math.isfinite(max_decay) and 0.0 <= max_decay < 1.0):
        raise ValueError(f"ema_decay: max_decay = {max_decay} must be in [0, 1)")
    if not (math.isfinite(power) and power >= 0.0):
        raise ValueError(f"ema_decay: power = {power} must be finite and >= 0")
    n = float(num_updates)
    warm = (1.0 + n) / (10.0 + n) if power == 0.0 else 1.0 - (1.0 + n) ** (-power)
    return min(max_decay, warm)


class EMA:
    """``shadow = d * shadow + (1 - d) * param`` with ``d = ema_decay(n, max_decay, power)``
    (see :func:`ema_decay`)."""

    def __init__(self, model: nn.Module, max_decay: float = 0.999, power: float = 0.0) -> None:
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        ema_decay(0, max_decay, power)  # validate here, not at the first update
        self.max_decay = max_decay
        self.power = power
        self.num_updates = 0

    def decay(self) -> float:
        return ema_decay(self.num_updates, self.max_decay, self.power)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        d = self.decay()
        for e, p in zip(self.model.parameters(), model.parameters()):
            e.mul_(d).add_(p.detach(), alpha=1.0 - d)
        for e, b in zip(self.model.buffers(), model.buffers()):
            e.copy_(b)
        self.num_updates += 1

    def state_dict(self) -> dict[str, Any]:
        return {"model": self.model.state_dict(), "num_updates": self.num_updates, "max_decay": self.max_decay,
                "power": self.power}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Restore; a state without ``power`` (written before it existed) keeps this EMA's
        (the trainer builds it from the checkpoint's train config: 0 there, the old rule)."""
        self.model.load_state_dict(d["model"])
        self.num_updates = int(d["num_updates"])
        self.max_decay = float(d.get("max_decay", self.max_decay))
        self.power = float(d.get("power", self.power))
