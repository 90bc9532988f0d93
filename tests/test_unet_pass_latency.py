"""benchmarks/unet_pass_latency.py: the U-Net pass timed eager (the baseline), traced and in bf16, in one run."""

from __future__ import annotations

import json

import pytest
from benchmark_module import load_benchmark

upl = load_benchmark("unet_pass_latency")


def test_it_times_every_variant_at_every_batch_and_counts_the_same_flops(capsys):
    assert upl.main(["--batch", "1,2", "--passes", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = out["rows"]
    assert [(r["batch"], r["variant"]) for r in rows] == [
        (b, v) for b in (1, 2) for v in ("eager", "traced", "bf16")]
    assert out["budget_ms"] == 50.0 and out["inference_steps"] == 6 and out["down_dims"] == [128, 256]
    assert all(r["passes"] == 2 and 0 < r["ms_median"] <= r["ms_p95"] for r in rows)
    flops = [r["gflops"] * r["ms_median"] * 1e6 for r in rows]  # the counted FLOPs of each row's pass
    assert flops[1] == pytest.approx(flops[0], rel=1e-9) and flops[2] == pytest.approx(flops[0], rel=1e-9)
    assert flops[3] == pytest.approx(2 * flops[0], rel=1e-9)  # batch 2 does twice the work of batch 1
    assert 6.5e7 < flops[0] < 8.5e7  # the wide U-Net (128, 256) over 16 steps: ~75 MFLOP a pass at batch 1
    assert all(r["call_floor_ms"] == pytest.approx(6 * r["ms_median"]) for r in rows)
    assert rows[0]["x_baseline"] == 1.0 and rows[3]["x_baseline"] == 1.0
    bf16 = [r for r in rows if r["variant"] == "bf16"]
    assert all(0 < r["max_rel_error"] < 0.05 for r in bf16)  # bf16 carries ~3 significant digits
    assert all(r["max_rel_error"] == 0.0 for r in rows if r["variant"] != "bf16")
    assert out["matmul_gflops"] > 0


def test_bad_arguments_are_one_line_errors(capsys):
    for argv in (["--batch", "0"], ["--batch", "x"], ["--batch", ""], ["--passes", "0"], ["--threads", "0"],
                 ["--batch", "1,nan"], ["--checkpoint", "nope.pt"], ["--checkpoint", str(upl.ROOT / "README.md")]):
        assert upl.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("unet_pass_latency: error:") and err.count("\n") == 1
