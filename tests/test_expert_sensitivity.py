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


def test_a_back_off_plan_reads_as_the_backoff_decision():
    class Backs:
        def reset(self):
            pass

        def plan_from(self, env):
            self.log.append((2, (False, 0), 1, "S", 1.0, 0.5, 8, False, False))  # a push tried first
            self.log.append(("backoff", 2))  # then the back-off was executed
            return [np.array([1.0, 2.0])] * 6

    targets, dec = es.plan_with_decision(Backs(), None)
    assert dec == ("backoff",) and targets.shape == (es.K, 2)


def test_placement_margin_is_the_distance_inside_the_phase_two_tolerance():
    from policy.pushl.expert import cog_world, target_poses
    from policy.pushl.expert_state import StateExpert, StateExpertConfig
    from transforms.blocks import BLOCK_NAMES

    T = target_poses(False)
    poses = T.copy()
    poses[1] = (120.0, 400.0, 0.0)
    ex = StateExpert()
    assert ex.choose_plan(poses) == (False, 0)
    tol = ex.cfg.place_pos_tol
    assert np.isclose(es.placement_margin(ex, poses), min(tol, ex.cfg.place_ang_tol * 50.0))
    poses[0, 0] += 2.0  # 2 units off: 1.5 inside the 3.5-unit tolerance (the angle margin is 2)
    assert np.isclose(np.linalg.norm(cog_world(BLOCK_NAMES[0], poses[0]) - cog_world(BLOCK_NAMES[0], T[0])), 2.0)
    assert np.isclose(es.placement_margin(ex, poses), tol - 2.0)
    slack = StateExpert(StateExpertConfig(place_slack=2.0))
    assert np.isclose(es.placement_margin(slack, poses), min(2 * tol - 2.0, 2 * 0.04 * 50.0))
    rows = [{"phase": 2, "margin": 0.5}, {"phase": 3, "margin": 3.0}, {"phase": 1, "margin": -9.0}]
    assert es.placement_summary(rows) == {"states_phase_2_3": 2, "margin_median": 1.75, "within_1_unit": 0.5}


def test_the_legacy_planner_and_bad_specs_are_refused_before_any_work(capsys):
    assert es.main(["--expert", "expert-legacy", "--demos", str(DEMOS), "--states", "1"]) == 2
    assert "the legacy planner does not plan from the state alone" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        es.main(["--expert", "expert:place_slack=nan", "--demos", str(DEMOS)])
    assert info.value.code == 2 and "place_slack='nan': expected a finite number" in capsys.readouterr().err
