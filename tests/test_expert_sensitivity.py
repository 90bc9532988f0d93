"""The expert-sensitivity benchmark: nudges, decisions, and that a zero nudge changes nothing."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.append(str(ROOT / "benchmarks"))
import expert_sensitivity as es  # noqa: E402

DEMOS = ROOT / "fixtures/demos/pushl_expert_plan_starts_1223_15.hdf5"


def test_nudge_moves_positions_and_angles_only():
    snap = tuple(float(i) for i in range(16))
    assert es.nudged(snap, 0.0, np.random.default_rng(0)) == snap
    out = np.array(es.nudged(snap, 2.0, np.random.default_rng(0)))
    moved = np.flatnonzero(np.abs(out - np.array(snap)) > 0)
    assert moved.tolist() == [0, 1, 2, 6, 7, 8, 12, 13]  # block u, v, theta; pusher u, v; no velocity
    d = out - np.array(snap)
    assert np.all(np.abs(d[[2, 8]]) < np.abs(d[[0, 1, 6, 7]]).max())  # angles scaled by 1 / ANGLE_ARM


def test_changed_decision_names_the_first_difference():
    a = (1, (False, 0), 1, "S", False, False)
    assert es.changed_decision(a, a) == "same decision"
    assert es.changed_decision(a, (2, (False, 0), 0, "T", False, False)) == "phase"
    assert es.changed_decision(a, (1, (True, 0), 1, "S", False, False)) == "plan"
    assert es.changed_decision(a, (1, (False, 0), 0, "S", False, False)) == "block"
    assert es.changed_decision(a, (1, (False, 0), 1, "Tc", False, False)) == "kind"
    assert es.changed_decision(a, (1, (False, 0), 1, "S", True, False)) == "relaxed/escape"
    assert es.changed_decision(a, ("backoff",)) == "backoff"
    assert es.plan_change(np.zeros((4, 2)), np.array([[3.0, 4.0]] * 3)) == (5.0, 5.0)


@pytest.mark.skipif(not DEMOS.is_file(), reason="fixture missing")
def test_a_zero_nudge_changes_no_plan_and_a_large_one_does():
    from policy.pushl.demos import read_demos

    demos, _ = read_demos(DEMOS)
    rows = es.measure(demos[:1], states=3, eps_list=[0.0, 20.0], repeats=1, progress=False)
    assert len(rows) == 3
    s0, s20 = es.summarize(rows, [0.0, 20.0])
    assert s0["first_change_median"] == 0.0 and s0["states_over_5"] == 0.0
    assert s0["changed_decision"] == {"same decision": 3}
    assert s20["max_change_median"] > 5.0  # a block moved 20 units is planned for differently
    md = es.markdown({"repeats": 1, "by_eps": [s0, s20], "policy": None})
    assert "| 0 | 0.00 / 0.00 | 0.00 | 0% | 0% | same decision 3 |" in md.splitlines()


def test_bad_arguments_are_one_line(capsys):
    assert es.main(["--eps", "0,-1"]) == 2
    assert "each nudge must lie in [0, 50]" in capsys.readouterr().err
    assert es.main(["--demos", str(ROOT / "README.md")]) == 2
    assert "not an HDF5 file" in capsys.readouterr().err
    assert es.main(["--checkpoint", "nope.pt"]) == 2
    assert "checkpoint nope.pt: no such file" in capsys.readouterr().err
    assert es.main(["--checkpoint", str(ROOT / "fixtures/policy/ours.pt"), "--eps", "0,2", "--split-eps", "1"]) == 2
    assert "--split-eps 1: must be one of --eps (0, 2)" in capsys.readouterr().err
