"""Training throughput with 1 vs 2 torch threads (issue #15 step 5: one run at a time).

    python benchmarks/train_threads.py [--data fixtures/demos/pushl_expert_200.hdf5]
        [--variant ours] [--batch 64,256] [--seconds 60] [--json]

For each batch size, the same trainer (the variant's default network) runs ``--seconds`` of
optimiser steps with ``torch.set_num_threads(1)``, then with 2, alternating
1, 2, 1, 2 (two timed blocks each, after 20 warm-up steps) so that a change in the
machine's load hits both settings alike. Prints steps/s for each and the ratio 2 / 1.
Reading: one run on 2 threads finishes its schedule sooner when the ratio exceeds 1; two
runs side by side on one thread each make 2x the 1-thread rate in total. Run it on a quiet
machine (nothing else on the cores) and say so with the numbers.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def steps_per_second(trainer, seconds: float) -> float:
    """Optimiser steps per second of ``trainer`` over about ``seconds`` of wall time."""
    t0, n = time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        trainer.train_step()
        n += 1
    return n / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    import torch

    from policy.diffusion.config import PolicyConfig, TrainConfig
    from policy.diffusion.dataset import load_demonstrations
    from policy.diffusion.trainer import Trainer
    from s2r.argtypes import int_list

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT / "fixtures/demos/pushl_expert_200.hdf5")
    ap.add_argument("--variant", default="ours", choices=["ours", "ours-no-inv", "dp"])
    ap.add_argument("--batch", type=int_list(1, None, "batch sizes"), default=[64, 256])
    ap.add_argument("--seconds", type=float, default=60.0, help="seconds per timed block (4 blocks per batch size)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if not (args.seconds > 0 and args.seconds < 3600):
        print("train_threads: error: --seconds must be in (0, 3600)", file=sys.stderr)
        return 2
    if not args.data.is_file():
        print(f"train_threads: error: demonstrations {args.data}: no such file", file=sys.stderr)
        return 2
    demos = load_demonstrations(args.data)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for batch in args.batch:
            tr = Trainer(demos, PolicyConfig(variant=args.variant), TrainConfig(batch_size=batch), tmp)
            rates: dict[int, list[float]] = {1: [], 2: []}
            for threads in (1, 2, 1, 2):
                torch.set_num_threads(threads)
                for _ in range(20):
                    tr.train_step()
                rates[threads].append(steps_per_second(tr, args.seconds))
                print(f"batch {batch}, {threads} thread(s): {rates[threads][-1]:.2f} steps/s", file=sys.stderr)
            r1, r2 = sum(rates[1]) / 2, sum(rates[2]) / 2
            rows.append({"batch": batch, "steps_per_s_1_thread": r1, "steps_per_s_2_threads": r2,
                         "ratio_2_over_1": r2 / r1, "blocks": rates})
    out = {"variant": args.variant, "data": str(args.data), "seconds_per_block": args.seconds, "rows": rows}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print("| batch | 1 thread (steps/s) | 2 threads (steps/s) | 2 / 1 |")
        print("|---|---|---|---|")
        for r in rows:
            print(f"| {r['batch']} | {r['steps_per_s_1_thread']:.2f} | {r['steps_per_s_2_threads']:.2f} | "
                  f"{r['ratio_2_over_1']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
