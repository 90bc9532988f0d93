"""Benchmark: milliseconds per U-Net pass of a state policy at the batch sizes a planning call
uses, against this CPU core's dense-matmul rate measured in the same run: where the floor of a
planning call lies.

    python benchmarks/unet_pass_latency.py [--checkpoint fixtures/policy/ours.pt]
        [--batch 1,4,8] [--passes 200] [--threads 1] [--json]

A planning call of ``N`` candidates runs ``num_inference_steps`` U-Net passes at batch N
(:class:`policy.diffusion.runtime.DiffusionPolicy`), so ``steps x (one pass at batch N)`` is
the least a call can cost with this network on this core, whatever the rest of the call does.
Per batch size, interleaved pass by pass on the same random inputs:

- ``eager`` (the baseline): the U-Net module as trained, under ``torch.inference_mode``;
- ``traced``: the TorchScript-traced, frozen copy the runtime plans with
  (:func:`policy.diffusion.runtime.traced_unet`, the shipped path);
- ``bf16``: the traced copy under ``torch.autocast("cpu", torch.bfloat16)`` (not used by the
  runtime; its largest output error relative to the largest fp32 output is printed).

Each row gives the median and p95 milliseconds, the arithmetic rate (GFLOP/s, the pass's FLOPs
counted by ``torch.utils.flop_counter.FlopCounterMode``), the rate of one fp32 matmul of the
size of the network's largest convolution at batch 8 (``torch.mm``, same thread count; the
reference for "compute-bound"), and the call floor ``steps x median`` against the issue's 50 ms
budget. Run it on a quiet machine: a second CPU-bound process roughly doubles the figures.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from candidates_latency import BUDGET_MS, positive_ints  # noqa: E402

#: The matmul reference: (M, K) @ (K, N), the wide U-Net's 256 -> 256 channel, kernel-5
#: convolution over 8 horizon steps at batch 8 written as one product (M = 8 x 8, K = 256 x 5).
MATMUL_SHAPE = (64, 1280, 256)


def _error(message: str) -> int:
    print(f"unet_pass_latency: error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, default=ROOT / "fixtures/policy/ours.pt")
    ap.add_argument("--batch", default="1,4,8", help="comma list of batch sizes (candidates per call; default 1,4,8)")
    ap.add_argument("--passes", type=int, default=200, help="timed passes per row (default 200)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1, the closed loop's)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    batches = positive_ints(args.batch)
    if batches is None:
        return _error(f"--batch {args.batch!r}: expected a comma list of integers >= 1")
    for flag, value in (("--passes", args.passes), ("--threads", args.threads)):
        if value < 1:
            return _error(f"{flag} {value}: expected an integer >= 1")
    if not args.checkpoint.is_file():
        return _error(f"{args.checkpoint}: no such file")

    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from policy.diffusion.checkpoint import load_checkpoint
    from policy.diffusion.runtime import model_from_checkpoint, traced_unet
    from s2r.core.errors import S2RError

    try:
        model, _, _ = model_from_checkpoint(load_checkpoint(args.checkpoint))
    except S2RError as exc:
        return _error(f"{args.checkpoint}: {exc}")
    torch.set_num_threads(args.threads)
    cfg, unet = model.cfg, model.unet.eval()
    width = cfg.state_dim if cfg.uses_states else cfg.action_dim

    class Autocast(torch.nn.Module):
        """The U-Net under bf16 autocast, fp32 out."""

        def __init__(self, net: torch.nn.Module) -> None:
            super().__init__()
            self.net = net

        def forward(self, *xs: torch.Tensor) -> torch.Tensor:
            with torch.autocast("cpu", dtype=torch.bfloat16):
                return self.net(*xs).float()

    gen = torch.Generator().manual_seed(0)

    def inputs(b: int) -> tuple[torch.Tensor, ...]:
        x = [torch.randn(b, cfg.T_p, width, generator=gen), torch.randint(0, cfg.diffusion.num_train_timesteps, (b,), generator=gen)]
        if cfg.obs_global_cond:
            x.append(torch.randn(b, cfg.cond_dim, generator=gen))
        return tuple(x)

    traced, bf16 = traced_unet(cfg, unet), traced_unet(cfg, Autocast(unet))
    variants = {"eager": unet, "traced": traced, "bf16": bf16}

    M, K, N = MATMUL_SHAPE
    a, w = torch.randn(M, K, generator=gen), torch.randn(K, N, generator=gen)
    rows, mm_ms = [], []
    with torch.inference_mode():
        for b in batches:
            x = inputs(b)
            with FlopCounterMode(display=False) as fc:
                ref = unet(*x)
            flops = float(fc.get_total_flops())
            err = float((bf16(*x) - ref).abs().max() / ref.abs().max().clamp_min(1e-12))
            for f in variants.values():  # warm-up (the TorchScript executor optimises during its first runs)
                for _ in range(5):
                    f(*x)
            ms: dict[str, list[float]] = {k: [] for k in variants}
            for _ in range(args.passes):  # interleaved, so a change of the machine's speed hits every row alike
                for k, f in variants.items():
                    t0 = time.perf_counter()
                    f(*x)
                    ms[k].append((time.perf_counter() - t0) * 1000.0)
                t0 = time.perf_counter()
                torch.mm(a, w)
                mm_ms.append((time.perf_counter() - t0) * 1000.0)
            base = float(np.median(ms["eager"]))
            for k, m in ms.items():
                med = float(np.median(m))
                rows.append({"batch": b, "variant": k, "passes": len(m), "ms_median": med, "ms_p95": float(np.percentile(m, 95)),
                             "gflops": flops / med / 1e6, "x_baseline": med / base,
                             "call_floor_ms": cfg.diffusion.num_inference_steps * med,
                             "max_rel_error": err if k == "bf16" else 0.0})
    mm_gflops = 2.0 * M * K * N / float(np.median(mm_ms)) / 1e6
    out = {"checkpoint": str(args.checkpoint), "machine": platform.processor() or platform.machine(),
           "threads": args.threads, "down_dims": list(cfg.unet.down_dims), "inference_steps": cfg.diffusion.num_inference_steps,
           "budget_ms": BUDGET_MS, "matmul_gflops": mm_gflops, "matmul_shape": list(MATMUL_SHAPE), "rows": rows}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"{args.checkpoint}: U-Net {tuple(cfg.unet.down_dims)}, {cfg.diffusion.num_inference_steps} passes a planning call, "
          f"{args.threads} thread(s); dense fp32 matmul {M}x{K} @ {K}x{N}: {mm_gflops:.0f} GFLOP/s")
    print("| batch (candidates) | pass | median ms | p95 ms | GFLOP/s | median / eager | call floor ms (budget 50) | bf16 error |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        tag = " (baseline)" if r["variant"] == "eager" else ""
        err = f"{r['max_rel_error']:.4f}" if r["variant"] == "bf16" else "-"
        print(f"| {r['batch']} | {r['variant']}{tag} | {r['ms_median']:.2f} | {r['ms_p95']:.2f} | {r['gflops']:.0f} | "
              f"{r['x_baseline']:.2f} | {r['call_floor_ms']:.1f} | {err} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
