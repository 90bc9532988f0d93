"""policy.pushl.pace and benchmarks/policy_pace.py: how fast an episode closes in on the goal."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policy.pushl.goal_distance import TILING_KEYPOINTS
from policy.pushl.pace import PaceConfig, episode_pace, summarize_pace

ROOT = Path(__file__).resolve().parent.parent
sys.path.append(str(ROOT / "benchmarks"))

import policy_pace as pp  # noqa: E402


def _episode(offsets: list[float], pusher_step: float = 5.0) -> np.ndarray:
    """Observations whose blocks sit on the nominal tiling shifted by ``offsets[t]`` along u
    (so the goal distance is exactly that offset), the pusher moving ``pusher_step`` along v."""
    obs = []
    for t, d in enumerate(offsets):
        shifted = (TILING_KEYPOINTS[0] + [d, 0.0]).reshape(-1)
        obs.append(np.concatenate([shifted, [100.0, 100.0 + pusher_step * t]]))
    return np.array(obs)


def test_the_pace_of_a_known_episode():
    obs = _episode([50] * 4 + [30] * 4 + [35] * 4 + [5] * 5)  # 16 steps: better, worse, better, static
    p = episode_pace(obs, PaceConfig(thresholds=(40, 20, 10, 1)))
    assert p["steps"] == 16
    assert p["first_below"] == {40.0: 4, 20.0: 12, 10.0: 12, 1.0: None}
    assert (p["better"], p["worse"], p["static"]) == (0.5, 0.25, 0.25)
    assert p["gained"] == pytest.approx(50.0) and p["lost"] == pytest.approx(5.0)
    assert p["pusher_step"] == pytest.approx(5.0)


def test_the_summary_takes_medians_over_the_episodes_that_reached_a_threshold():
    cfg = PaceConfig(thresholds=(40, 20))
    a = episode_pace(_episode([50] * 4 + [30] * 5), cfg)  # below 40 at step 4, never below 20
    b = episode_pace(_episode([50] * 8 + [10] * 5), cfg)  # both at step 8
    s = summarize_pace([a, b], cfg)
    assert s["first_below"] == {40.0: {"reached": 2, "median_step": 6.0}, 20.0: {"reached": 1, "median_step": 8.0}}
    assert s["better"] == pytest.approx((0.5 + 1 / 3) / 2) and s["gained"] == pytest.approx(30.0)
    with pytest.raises(ValueError, match="no episodes"):
        summarize_pace([], cfg)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.0, 60.0), min_size=1, max_size=30), st.integers(1, 6))
def test_the_interval_fractions_sum_to_one_and_the_net_gain_is_the_distance_closed(offsets, chunk):
    p = episode_pace(_episode(offsets), PaceConfig(chunk=chunk, static_units=0.0))
    n = (len(offsets) - 1) // chunk
    if n:
        assert p["better"] + p["worse"] + p["static"] == pytest.approx(1.0)
        # with static_units 0 every change counts: gained - lost = the distance closed over the intervals
        assert p["gained"] - p["lost"] == pytest.approx(offsets[0] - offsets[chunk * n], abs=1e-6)
    else:
        assert p["better"] == p["worse"] == p["static"] == 0.0


def test_bad_pace_inputs_name_what_was_expected():
    with pytest.raises(ValueError, match="thresholds"):
        PaceConfig(thresholds=(10.0, -1.0))
    with pytest.raises(ValueError, match="chunk"):
        PaceConfig(chunk=0)
    with pytest.raises(ValueError, match="static_units"):
        PaceConfig(static_units=float("nan"))
    with pytest.raises(ValueError, match=r"expected \(T \+ 1, 30\)"):
        episode_pace(np.zeros((5, 28)))


def test_the_benchmark_runs_the_baseline_and_the_policy_on_the_same_seeds(capsys):
    assert pp.main(["--seeds", "5001", "--max-steps", "8", "--thresholds", "200,1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["policy"] for r in out["rows"]] == ["expert", str(ROOT / "fixtures/policy/ours.pt")]
    for r in out["rows"]:
        assert r["episodes"] == 1 and r["successes"] == 0 and r["mean_steps_success"] is None
        # seed 5001 starts 120 units from the goal: below 200 at step 0, not below 1 within 8 steps
        assert r["first_below"] == {"200.0": {"reached": 1, "median_step": 0.0}, "1.0": {"reached": 0, "median_step": None}}
        assert r["better"] + r["worse"] + r["static"] == pytest.approx(1.0) and r["pusher_step"] > 0


@pytest.mark.parametrize("argv", [["--seeds", "x"], ["--max-steps", "0"], ["--thresholds", "0"], ["--thresholds", "a,b"],
                                  ["--thresholds", "nan"], ["--thresholds", ""], ["--max-steps", "-5"],
                                  ["--policy", "nope.pt"], ["--baseline", "nope"],
                                  ["--candidates", "0"], ["--candidates", "x"], ["--candidates", "1000"],
                                  ["--temperature", "-1"], ["--temperature", "nan"],
                                  ["--policy", "expert", "--candidates", "8"],
                                  ["--policy", str(ROOT / "fixtures/policy/dp.pt"), "--candidates", "8"]])
def test_bad_arguments_are_one_line_errors(argv, capsys):
    assert pp.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("policy_pace: error:") and err.count("\n") == 1


def test_a_checkpoint_that_is_not_one_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert pp.main(["--policy", str(bad), "--baseline", "expert", "--seeds", "5001", "--max-steps", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("policy_pace: error:") and str(bad) in err and "cannot be read" in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_the_sampling_flags_reach_the_policy_checkpoint_only():
    from policy.pushl.policy import load_policy

    # a run's EMA snapshot samples 1 plan at temperature 0.5 unless told; the flags set it as `policy eval` does
    d = load_policy(str(ROOT / "fixtures/policy/ours.pt"), diffusion={"candidates": 3, "temperature": 0.7}).cfg.diffusion
    assert (d.num_candidates, d.init_noise_temperature) == (3, 0.7)
    d = load_policy(str(ROOT / "fixtures/policy/ours.pt")).cfg.diffusion
    assert (d.num_candidates, d.init_noise_temperature) == (8, 0.75)  # the shipped config's (session 33)
    assert (d.sampler, d.num_inference_steps) == ("dpmpp2m", 6)  # (session 34)


def test_the_benchmark_reports_the_sampling_it_gave_the_policy(capsys):
    argv = ["--seeds", "5001", "--max-steps", "4", "--candidates", "2", "--temperature", "1", "--json"]
    assert pp.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["policy_sampling"] == {"candidates": 2, "temperature": 1.0}
    assert [r["episodes"] for r in out["rows"]] == [1, 1]
