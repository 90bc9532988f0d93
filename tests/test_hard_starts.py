"""Jittered copies of the 12 configurations, the paired test, and benchmarks/hard_starts.py."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.append(str(ROOT / "benchmarks"))

import hard_starts as hs  # noqa: E402
from policy.pushl.evaluate import load_named_init_states  # noqa: E402
from policy.pushl.jitter import POSITION_RANGE, jittered_starts  # noqa: E402
from policy.pushl.paired import paired_successes  # noqa: E402

CONFIGS = ROOT / "fixtures/eval/closed_loop_12.json"


def test_the_jittered_starts_stay_near_their_configuration_and_repeat_with_the_seed():
    named = load_named_init_states(CONFIGS)
    starts = jittered_starts(named, 10, 34)
    assert len(starts) == 120 and starts[0][0] == "near, small turn #0" and starts[-1][0] == "far, rotated both #9"
    again = jittered_starts(named, 10, 34)
    assert all(a[0] == b[0] and np.array_equal(a[1], b[1]) for a, b in zip(starts, again))
    assert not np.array_equal(jittered_starts(named, 1, 35)[0][1], starts[0][1])
    for i, (_, s) in enumerate(starts):
        base = named[i // 10][1]
        d = np.abs(s - base)
        assert d[[0, 1, 3, 4]].max() <= 15.0 + 1e-3 and d[[2, 5]].max() <= 0.2 + 1e-3 and d[[6, 7]].max() <= 20.0 + 1e-3
        assert POSITION_RANGE[0] <= s[[0, 1, 3, 4, 6, 7]].min() and s[[0, 1, 3, 4, 6, 7]].max() <= POSITION_RANGE[1]
    # the copies differ from each other and from the configuration
    assert len({tuple(s) for _, s in starts}) == 120


def test_bad_jitter_arguments_name_the_problem():
    named = load_named_init_states(CONFIGS)
    with pytest.raises(ValueError, match="copies"):
        jittered_starts(named, 0, 1)
    with pytest.raises(ValueError, match="angle half-width"):
        jittered_starts(named, 1, 1, angle=float("nan"))
    with pytest.raises(ValueError, match="start 'x' must be 8 finite numbers"):
        jittered_starts([("x", [1.0, 2.0])], 1, 1)


def test_the_paired_test_counts_the_discordant_episodes():
    r = paired_successes([True] * 7 + [False] * 3, [True] + [False] * 6 + [True, False, False])
    assert (r["both"], r["first_only"], r["second_only"]) == (1, 6, 1)
    assert r["p"] == pytest.approx(2 * (1 + 7) / 2**7)  # two-sided binomial, 1 of 7 discordant
    assert paired_successes([True, False], [True, False])["p"] == 1.0
    with pytest.raises(ValueError, match="the same"):
        paired_successes([True], [True, False])


def test_the_benchmark_pairs_every_policy_with_the_first(capsys, tmp_path):
    out_starts = tmp_path / "starts.json"
    argv = ["--policy", str(ROOT / "fixtures/policy/ours.pt"), "--policy", "expert", "--copies", "1",
            "--max-steps", "2", "--workers", "1", "--save-starts", str(out_starts), "--json"]
    assert hs.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    rows = out["rows"]
    assert [Path(r["policy"]).name for r in rows] == ["ours.pt", "expert"]
    assert all(r["episodes"] == 12 and sum(r["per_configuration"].values()) == r["successes"] for r in rows)
    assert rows[0]["paired_with_baseline"]["first_only"] == rows[0]["paired_with_baseline"]["second_only"] == 0
    for r in rows:  # each episode, in start order, with the start's name: runs on one seed pair across sessions
        eps = r["per_episode"]
        assert [e["name"] for e in eps] == [f"{n} #0" for n, _ in load_named_init_states(CONFIGS)]
        assert sum(e["success"] for e in eps) == r["successes"]
        assert all(e["steps"] <= 2 and 0.0 <= e["max_reward"] <= 1.0 for e in eps)
        assert np.mean([e["max_reward"] for e in eps]) == pytest.approx(r["mean_score"])
    saved = json.loads(out_starts.read_text())
    assert len(saved) == 12 and saved[0]["name"] == "near, small turn #0"


def test_bad_benchmark_arguments_are_one_line_errors(capsys, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('[{"name": "x", "state": [1, 2, "three"]}]')
    for argv in (["--configs", str(bad)], ["--copies", "0"], ["--workers", "0"], ["--max-steps", "0"], ["--policy", "nope.pt"],
                 ["--save-starts", str(tmp_path / "no" / "x.json")], ["--configs", str(tmp_path / "none.json")]):
        assert hs.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("hard_starts: error:") and err.count("\n") == 1
