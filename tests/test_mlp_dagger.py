"""benchmarks/mlp_dagger.py: its round seed blocks and its refusals, before any work."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.append(str(ROOT / "benchmarks"))
import mlp_dagger as md  # noqa: E402

DEMOS = ROOT / "fixtures/demos/pushl_expert_plan_starts_1223_15.hdf5"


def test_round_k_shifts_the_seed_range_by_its_size():
    assert md.seed_block("6000-6029", 1) == list(range(6000, 6030))
    assert md.seed_block("6000-6029", 3) == list(range(6060, 6090))
    assert md.seed_block("10,12", 2) == [12, 14]


@pytest.mark.parametrize("argv, needle", [
    (["--rounds", "-1"], "--rounds = -1: expected an integer >= 0"),
    (["--minutes", "nan"], "--minutes = nan: expected > 0"),
    (["--extra-fraction", "1"], "--extra-fraction = 1.0: expected a number in [0, 1)"),
    (["--collect-steps", "3"], "--collect-steps = 3: expected an integer >= 4"),
    (["--relative-weight", "-1"], "--relative-weight = -1.0: expected a number >= 0"),
    (["--relative-weight", "inf"], "--relative-weight = inf: expected a number >= 0"),
    (["--relative-weight", "2"], "--relative-weight = 2.0: expected 0 with --model mlp"),
    (["--continuation", "6"], "--continuation = 6: expected a multiple of 4 >= 4"),
    (["--continuation", "0"], "--continuation = 0: expected a multiple of 4 >= 4"),
    (["--tabu", "-1", "--model", "nn"], "--tabu = -1: expected an integer >= 0, and 0 with --model mlp"),
    (["--tabu", "8"], "--tabu = 8: expected an integer >= 0, and 0 with --model mlp"),
    (["--demos", "no/such.hdf5"], "demonstrations no/such.hdf5: no such file"),
    (["--collect-seeds", "99980-99999", "--rounds", "2"], "100000"),  # round 2 would reach the test seeds
])
def test_bad_arguments_exit_2_with_the_field_named(tmp_path, capsys, argv, needle):
    rc = md.main(["--demos", str(DEMOS), "--out", str(tmp_path / "out"), *argv])
    assert rc == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_a_rerun_with_another_learner_is_refused_before_any_work(tmp_path, capsys):
    import json

    out = tmp_path / "out"
    out.mkdir()
    (out / "rounds.jsonl").write_text(json.dumps({"round": 0, "model": "nn", "relative_weight": 2.0}) + "\n")
    assert md.main(["--demos", str(DEMOS), "--out", str(out), "--model", "nn", "--relative-weight", "1"]) == 2
    assert "holds rounds of --model nn (relative weight 2.0, frame world, continuation 4, tabu 0)" in capsys.readouterr().err
    assert md.main(["--demos", str(DEMOS), "--out", str(out)]) == 2  # the MLP
    assert "use another --out" in capsys.readouterr().err
    # the same lookup, carried over in another frame
    assert md.main(["--demos", str(DEMOS), "--out", str(out), "--model", "nn", "--relative-weight", "2",
                    "--frame", "block"]) == 2
    assert "frame world, continuation 4, tabu 0), not of these flags" in capsys.readouterr().err
    # the same lookup with its tabu list on
    assert md.main(["--demos", str(DEMOS), "--out", str(out), "--model", "nn", "--relative-weight", "2",
                    "--tabu", "8"]) == 2
    assert "tabu 0), not of these flags" in capsys.readouterr().err
    assert md.main(["--demos", str(DEMOS), "--out", str(tmp_path / "o2"), "--frame", "block"]) == 2
    assert "--frame = 'block': expected world with --model mlp" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["rounds.jsonl"]


def test_a_longer_continuation_adds_the_expert_path_as_entries():
    import numpy as np
    import torch

    import mlp_baseline as mb

    X, Y, _ = mb.windows(DEMOS)
    mx, sx, my, sy = X.mean(0), X.std(0) + 1e-6, Y.mean(0), Y.std(0) + 1e-6
    nn = mb.NearestNeighbour(torch.as_tensor((X - mx) / sx, dtype=torch.float32),
                             torch.as_tensor((Y - my) / sy, dtype=torch.float32))
    xs, ys, counts = md.collect(nn, (mx, sx, my, sy), [6000], 8, continuation=8)
    # 8 learner steps: labels at steps 0 and 4, each with the learner's state and the expert's 4th
    assert counts["labels"] == 2 and counts["entries"] == 4 and xs.shape == (4, 60) and ys.shape == (4, 8)
    # an entry on the expert's path starts where the label's 4 targets have taken the pusher:
    # its previous observation is the one after the label's 3rd target, so the pair moved
    assert not np.allclose(xs[1, 30:60], xs[0, 30:60])
    xs4, ys4, c4 = md.collect(nn, (mx, sx, my, sy), [6000], 8)
    assert c4["labels"] == 2 and c4["entries"] == 2
    assert np.allclose(xs4, xs[[0, 2]]) and np.allclose(ys4, ys[[0, 2]])  # the learner's own states are the same
