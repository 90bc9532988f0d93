"""benchmarks/self_demos.py: a checkpoint's successful rollouts written as plan-start
demonstrations that replay to success, merged with a demonstrations file; bad input refused
before any rollout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from policy.diffusion.dataset import load_demonstrations
from policy.pushl.demos import read_demos
from policy.pushl.env import PushLEnv

from benchmark_module import load_benchmark  # noqa: E402  (tests folder is on sys.path under pytest)

ROOT = Path(__file__).resolve().parent.parent
OURS = ROOT / "fixtures" / "policy" / "ours_paper.pt"  # session 26-28 ours.pt, which made round 1
BASE = ROOT / "fixtures" / "demos" / "pushl_expert_plan_starts_1223_15.hdf5"
#: a training seed the shipped policy solves in 138 steps (session 28's collection), one it does not in 40
QUICK, SLOW = 8241, 8000


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("self_demos")


def test_successes_are_written_as_plan_start_demos_that_replay(bench, tmp_path, capsys):
    out = tmp_path / "merged.hdf5"
    rc = bench.main(["--checkpoint", str(OURS), "--seeds", f"{QUICK},{SLOW}", "--max-steps", "200",
                     "--out", str(out), "--merge-with", str(BASE), "--json"])
    assert rc == 0
    import json

    res = json.loads(capsys.readouterr().out)
    assert res["episodes"] == 2 and res["successes"] == 1 and res["per_episode"][1]["success"] is False
    steps = res["per_episode"][0]["steps"]
    assert 100 <= steps <= 200 and res["steps_written"] == steps
    demos, _ = read_demos(out)
    base, _ = read_demos(BASE)
    assert len(demos) == len(base) + 1  # the base demonstrations and the one success
    mine = [d for d in demos if d["seed"] == QUICK][0]
    assert len(mine["actions"]) == steps
    assert np.array_equal(np.flatnonzero(mine["plan_start"]), np.arange(0, steps, 4))
    # the stored actions replayed from the stored initial state reach success at the last step
    env = PushLEnv.replayed(mine["init_state"], mine["actions"][:-1])
    assert np.allclose(env.get_state(), mine["state"][-1], atol=1e-6)
    *_, success, _, _ = env.step(mine["actions"][-1])
    assert success
    d = load_demonstrations(out)
    assert d.num_episodes == len(base) + 1 and int(d.plan_start.sum()) == len(range(0, steps, 4)) + int(
        sum(x["plan_start"].sum() for x in demos if x["seed"] != QUICK))


def test_keep_max_steps_writes_only_the_faster_successes(bench, tmp_path, capsys):
    """Seed 8241 is solved in 138 steps: with ``--keep-max-steps 100`` it counts as a success
    and is not written; the file holds no demonstration."""
    import json

    out = tmp_path / "fast.hdf5"
    assert bench.main(["--checkpoint", str(OURS), "--seeds", str(QUICK), "--max-steps", "200",
                       "--keep-max-steps", "100", "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["successes"] == 1 and res["written"] == 0 and res["steps_written"] == 0
    assert res["per_episode"][0]["steps"] > 100
    demos, meta = read_demos(out)
    assert demos == [] and meta["keep_max_steps"] == 100


def test_independent_angle_starts_are_rolled_out_and_recorded(bench, tmp_path, capsys):
    """``--starts independent-angles``: the episode starts at
    :func:`policy.pushl.task.independent_angles_state` (L1 at its own angle), and the file says so."""
    import json

    from policy.pushl.task import independent_angles_state, reset_state

    seed, (r, T_a) = bench._episode((str(OURS), {}, QUICK, 2, "independent-angles"))
    assert seed == QUICK and T_a == 4 and r.steps == 2
    assert np.array_equal(r.init_state, independent_angles_state(QUICK))
    assert r.init_state[5] != reset_state(QUICK)[5]
    out = tmp_path / "ia.hdf5"
    assert bench.main(["--checkpoint", str(OURS), "--seeds", str(QUICK), "--max-steps", "2",
                       "--starts", "independent-angles", "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["starts"] == "independent-angles" and res["successes"] == 0
    assert read_demos(out)[1]["starts"] == "independent-angles"
    with pytest.raises(ValueError, match="starts must be one of"):
        bench.collect_successes(str(OURS), [QUICK], 2, starts="sideways", progress=False)


@pytest.mark.parametrize("args, message", [
    (["--seeds", "100000-100001"], "test seed"),
    (["--seeds", "5400-5401"], "validation seeds"),
    (["--seeds", "8000", "--max-steps", "0"], "--max-steps (0)"),
    (["--seeds", "8000", "--checkpoint", "nowhere.pt"], "no such file"),
    (["--seeds", "8000", "--candidates", "0"], "--candidates (0)"),
    (["--seeds", "8000", "--temperature", "nan"], "--temperature (nan)"),
    (["--seeds", "8000", "--out", "/nonexistent/dir/x.hdf5"], "not writable"),
    (["--seeds", "8000", "--merge-with", "missing.hdf5"], "does not exist"),
    (["--seeds", "8000", "--merge-with", str(ROOT / "README.md")], "not an HDF5 file"),
    (["--seeds", "8000", "--checkpoint", str(ROOT / "README.md")], "cannot be read as a torch checkpoint"),
    (["--seeds", "abc"], "expected A-B"),
    (["--seeds", ""], "expected A-B"),
    (["--seeds", "8000", "--workers", "-1"], "--workers (-1)"),
    (["--seeds", "8000", "--keep-max-steps", "0"], "--keep-max-steps (0)"),
    (["--seeds", "8000", "--max-steps", "200", "--keep-max-steps", "300"], "--keep-max-steps (300)"),
    (["--seeds", "40-60", "--starts", "independent-angles"], "needs seeds > 50"),
])
def test_bad_input_is_refused_before_any_rollout(bench, tmp_path, capsys, args, message):
    argv = ["--checkpoint", str(OURS), "--out", str(tmp_path / "x.hdf5")] + args
    assert bench.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("self_demos: ") and message in err and "Traceback" not in err
    assert not (tmp_path / "x.hdf5").exists()
