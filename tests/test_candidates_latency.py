"""benchmarks/candidates_latency.py: one plan (the baseline) and N candidates timed in one run."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.append(str(ROOT / "benchmarks"))

import candidates_latency as cl  # noqa: E402


def test_it_times_the_baseline_and_the_candidates_on_the_same_windows(capsys):
    assert cl.main(["--candidates", "1,3", "--calls", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["candidates"] for r in out["rows"]] == [1, 3]
    assert all(r["calls"] == 3 and 0 < r["ms_median"] <= r["ms_p95"] for r in out["rows"])
    assert out["budget_ms"] == 50.0
    assert all((r["sampler"], r["inference_steps"]) == ("dpmpp2m", 6) for r in out["rows"])  # the checkpoint's own
    windows = cl.planning_windows(ROOT / "fixtures/demos/pushl_expert_heldout_12.hdf5", 2, 5)
    assert len(windows) == 5 and all(w.shape == (2, 30) for w in windows)


def test_it_times_every_candidate_count_at_every_listed_step_count(capsys):
    assert cl.main(["--candidates", "1,2", "--inference-steps", "8,2", "--calls", "2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [(r["candidates"], r["inference_steps"]) for r in rows] == [(1, 8), (2, 8), (1, 2), (2, 2)]
    assert rows[0]["x_baseline"] == 1.0


def test_it_times_every_row_at_every_listed_thread_count(capsys):
    assert cl.main(["--candidates", "1,2", "--threads", "1,2", "--calls", "2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [(r["candidates"], r["threads"]) for r in rows] == [(1, 1), (2, 1), (1, 2), (2, 2)]


def test_it_times_every_row_with_every_listed_sampler(capsys):
    assert cl.main(["--candidates", "2", "--samplers", "ddim,dpmpp2m", "--inference-steps", "6", "--calls", "2",
                    "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [(r["sampler"], r["inference_steps"]) for r in rows] == [("ddim", 6), ("dpmpp2m", 6)]


def test_it_times_every_row_at_every_listed_precision(capsys):
    from policy.diffusion.precision import native_bf16

    assert cl.main(["--candidates", "1,2", "--precisions", "fp32,bf16", "--calls", "2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    bf16 = "bf16" if native_bf16() else "fp32"  # planned in fp32 where the CPU lacks bfloat16
    assert [(r["candidates"], r["precision"]) for r in rows] == [(1, "fp32"), (2, "fp32"), (1, bf16), (2, bf16)]


def test_an_n_over_k_row_cuts_the_candidates(capsys):
    assert cl.main(["--candidates", "1,4,4/2", "--cut-after", "3", "--calls", "2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [(r["candidates"], r["kept"], r["cut_after"]) for r in rows] == [(1, 1, None), (4, 4, None), (4, 2, 3)]
    assert cl._candidate_specs("8, 8/4") == [(8, 0), (8, 4)]
    assert cl._candidate_specs("4/8") is None and cl._candidate_specs("8/0") is None and cl._candidate_specs("8/") is None


def test_bad_arguments_and_an_action_policy_are_one_line_errors(capsys):
    for argv in (["--candidates", "0"], ["--candidates", "x"], ["--calls", "0"], ["--candidates", "4/8"],
                 ["--cut-after", "0"],
                 ["--inference-steps", "0"], ["--inference-steps", "4,x"],
                 ["--threads", "0"], ["--threads", "two"], ["--samplers", "heun"], ["--samplers", ","],
                 ["--precisions", "fp16"], ["--precisions", ""],
                 ["--checkpoint", "nope.pt"]):
        assert cl.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("candidates_latency: error:") and err.count("\n") == 1
    assert cl.main(["--checkpoint", str(ROOT / "fixtures/policy/dp.pt"), "--candidates", "2", "--calls", "1"]) == 2
    assert "variant dp predicts actions only" in capsys.readouterr().err
