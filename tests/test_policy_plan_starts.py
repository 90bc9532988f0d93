"""Plan starts: the demonstrations record where the state expert planned from the state, and
``--windows plan-starts`` trains on those windows alone (their future is a function of the
state; inside a chunk it is the plan of an earlier step)."""

from __future__ import annotations

import numpy as np
import pytest

from policy.diffusion.dataset import WindowSampler, load_demonstrations
from policy.pushl.demos import _episode, read_demos, write_demos
from policy.pushl.env import PushLEnv
from policy.pushl.expert_state import StateExpert
from s2r.cli import main
from s2r.core.errors import ConfigError

from test_policy_train import write_demos as write_synthetic_demos  # noqa: E402  (tests folder is on sys.path)

SEED = 1000  # the shipped demonstrations' first seed; solved in ~250 steps


@pytest.fixture(scope="module")
def episode() -> dict:
    d = _episode(SEED, 500, "expert", 4)
    assert d is not None
    return d


def test_plan_starts_are_where_a_fresh_expert_gives_the_demonstrated_targets(episode):
    ps = episode["plan_start"].astype(bool)
    A = np.asarray(episode["actions"])
    assert len(ps) == len(A) and ps[0]
    starts = np.flatnonzero(ps)
    assert np.diff(starts).max() <= 4  # at most replan_every targets are executed per plan
    assert len({int(s) % 4 for s in starts}) > 1  # shorter plans shift the starts off the multiples of 4
    for t in starts[[1, len(starts) // 2, -2]]:
        env = PushLEnv.replayed(episode["init_state"], A[:t])
        nxt = int(starts[starts > t][0])
        plan = np.asarray(StateExpert().plan_from(env))
        # at a plan start the demonstration's next targets are the fresh plan's, exactly
        assert np.array_equal(plan[: nxt - t].astype(np.float32), A[t:nxt].astype(np.float32))


def test_plan_start_round_trips_and_enters_the_fingerprint(episode, tmp_path):
    write_demos(tmp_path / "with.hdf5", [episode], expert="expert")
    bare = {k: v for k, v in episode.items() if k != "plan_start"}
    write_demos(tmp_path / "without.hdf5", [bare], expert="expert")
    back, _ = read_demos(tmp_path / "with.hdf5")
    assert np.array_equal(back[0]["plan_start"], episode["plan_start"])
    w, wo = load_demonstrations(tmp_path / "with.hdf5"), load_demonstrations(tmp_path / "without.hdf5")
    assert np.array_equal(w.plan_start, episode["plan_start"].astype(bool)) and wo.plan_start is None
    assert w.fingerprint != wo.fingerprint and np.array_equal(w.states, wo.states)


def test_plan_start_windows_are_exactly_those_labelled_at_a_plan_start(episode, tmp_path):
    write_demos(tmp_path / "d.hdf5", [episode], expert="expert")
    demos = load_demonstrations(tmp_path / "d.hdf5")
    T_p, T_s, T_a = 16, 2, 4
    full = WindowSampler(demos, T_p, T_s, T_a)
    kept = WindowSampler(demos, T_p, T_s, T_a, windows="plan-starts")
    labelled_full = full.starts + T_s - 1
    expect = labelled_full[demos.plan_start[labelled_full]]
    assert np.array_equal(kept.starts + T_s - 1, expect) and 0 < len(kept) < len(full)
    assert len(kept) == int(demos.plan_start[: labelled_full.max() + 1].sum())


def test_plan_start_windows_need_files_that_record_them(tmp_path):
    demos = load_demonstrations(write_synthetic_demos(tmp_path / "old.hdf5"))
    with pytest.raises(ConfigError, match="no plan_start"):
        WindowSampler(demos, 8, 2, 4, windows="plan-starts")
    with pytest.raises(ConfigError, match="windows = 'some'"):
        WindowSampler(demos, 8, 2, 4, windows="some")


def test_train_cli_refuses_plan_starts_on_an_old_file(tmp_path, capsys):
    data = write_synthetic_demos(tmp_path / "old.hdf5")
    rc = main(["policy", "train", "--data", str(data), "--variant", "ours", "--out", str(tmp_path / "run"),
               "--steps", "2", "--windows", "plan-starts"])
    assert rc == 2 and "no plan_start" in capsys.readouterr().err


def test_mlp_baseline_marks_the_plan_start_steps(episode, tmp_path, capsys):
    from benchmark_module import load_benchmark

    mb = load_benchmark("mlp_baseline")
    write_demos(tmp_path / "d.hdf5", [episode], expert="expert")
    X, Y, ps = mb.windows(tmp_path / "d.hdf5")
    assert len(X) == len(Y) == len(episode["actions"])
    assert np.array_equal(ps, episode["plan_start"].astype(bool))
    old = write_synthetic_demos(tmp_path / "old.hdf5")
    assert mb.windows(old)[2] is None
    assert mb.main(["--demos", str(old), "--heldout", str(old), "--windows", "plan-starts"]) == 2
    assert "no plan_start" in capsys.readouterr().err


def test_the_shipped_plan_start_demonstrations_record_their_plan_starts():
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "fixtures" / "demos" / "pushl_expert_plan_starts_100.hdf5"
    demos = load_demonstrations(path)
    assert demos.plan_start is not None and len(demos.plan_start) == 27784
    assert int(demos.plan_start.sum()) == 7226  # 26% of the steps
    kept = WindowSampler(demos, 16, 2, 4, windows="plan-starts")
    assert 0.2 < len(kept) / len(WindowSampler(demos, 16, 2, 4)) < 0.3


def test_the_three_plan_start_files_join_into_200_demonstrations(tmp_path):
    from pathlib import Path

    from policy.pushl.demos import merge_demo_files, read_demos

    d = Path(__file__).resolve().parent.parent / "fixtures" / "demos"
    parts = [d / f"pushl_expert_plan_starts_{n}.hdf5" for n in ("100", "1119_85", "1223_15")]
    assert merge_demo_files(parts, tmp_path / "ps_200.hdf5") == 200
    demos, _ = read_demos(tmp_path / "ps_200.hdf5")
    seeds = [x["seed"] for x in demos]
    assert seeds[0] == 1000 and seeds[-1] == 1241 and len(set(seeds)) == 200
    assert sum(len(x["actions"]) for x in demos) == 55406
    assert sum(int(x["plan_start"].sum()) for x in demos) == 14413
