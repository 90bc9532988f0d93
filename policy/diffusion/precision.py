"""The arithmetic precision of the U-Net's passes at inference (``diffusion.precision``).

``"fp32"`` runs the network as trained. ``"bf16"`` runs its matrix products and
convolutions in bfloat16 under CPU autocast (weights and inputs cast per op, norms and
the output kept in float32), which a CPU with native bfloat16 (AVX512-BF16 or AMX)
computes faster: session 40, one thread, the shipped ``ours.pt`` at batch 8, 7.1-7.4 ms a
pass against fp32's 9.1-12.4 in the same run (``benchmarks/candidates_latency.py
--precisions fp32,bf16`` times whole planning calls: 42.0 against 51.2 ms in the same
run). Its output differs from fp32's by about 0.6% (relative norm), so it is a sampling
setting judged closed loop like the sampler, not a free speed-up: on validation seeds
20460-20659 it solved 158 against fp32's 161 of 200 (p 0.77), so fp32 stays the default.
Training always runs in fp32.
"""

from __future__ import annotations

import torch

from policy.diffusion.config import PRECISIONS


class Bf16Autocast(torch.nn.Module):
    """``net`` run under CPU bfloat16 autocast, its output returned in float32 (same call
    signature as ``net``: noisy sequence (B, T, C), step (B,)[, condition (B, D)])."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, *args: torch.Tensor) -> torch.Tensor:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = self.net(*args)
        return out.float()


def at_precision(net: torch.nn.Module, precision: str) -> torch.nn.Module:
    """``net`` as it runs at ``precision`` (``"fp32"``: ``net`` itself; ``"bf16"``: wrapped
    in :class:`Bf16Autocast`, in ``net``'s train/eval mode).

    Raises:
        ValueError: ``precision`` is not one of :data:`PRECISIONS`.
    """
    if precision == "fp32":
        return net
    if precision == "bf16":
        return Bf16Autocast(net).train(net.training)
    raise ValueError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")


def native_bf16() -> bool:
    """Whether this CPU computes bfloat16 natively (oneDNN's check: AVX512-BF16 or AMX);
    without it bf16 runs slower than fp32."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False
