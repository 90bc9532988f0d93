"""The MLP / nearest-neighbour baseline's closed-loop wrapper sees what it was trained on."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.append(str(ROOT / "benchmarks"))
import mlp_baseline as mb  # noqa: E402
import policy_handover  # noqa: E402


class Recorder:
    """A 'network' that records its inputs and returns zeros (targets = the pusher)."""

    def __init__(self) -> None:
        self.inputs: list[np.ndarray] = []

    def __call__(self, x):
        self.inputs.append(x.numpy()[0].copy())
        return torch.zeros(1, 2 * mb.K)


def test_the_closed_loop_plans_from_the_previous_step_not_the_previous_plan():
    net = Recorder()
    stats = (np.zeros(60), np.ones(60), np.zeros(2 * mb.K), np.ones(2 * mb.K))
    pol = mb.MLPPolicy(net, stats)
    pol.reset()
    obs = [np.full(30, float(i)) for i in range(9)]
    out = [pol.act(o) for o in obs]
    assert len(out) == 9 and all(a.shape == (2,) for a in out)  # one target per call
    assert len(net.inputs) == 3  # a plan at steps 0, 4 and 8
    assert np.allclose(net.inputs[0], 0.0)  # the first observation repeated at the start
    assert np.allclose(net.inputs[1][:30], 3.0) and np.allclose(net.inputs[1][30:], 4.0)  # (s_3, s_4)
    assert np.allclose(net.inputs[2][:30], 7.0) and np.allclose(net.inputs[2][30:], 8.0)
    pol.prime(np.stack(obs[:5]))  # a takeover: the next plan sees (s_4, s_now)
    pol.act(np.full(30, 50.0))
    assert np.allclose(net.inputs[3][:30], 4.0) and np.allclose(net.inputs[3][30:], 50.0)


def test_a_nearest_neighbour_on_its_own_demonstration_finishes_it_from_a_takeover(tmp_path):
    demos_path = ROOT / "fixtures/demos/pushl_expert_plan_starts_1223_15.hdf5"
    from policy.pushl.demos import read_demos

    X, Y, _ = mb.windows(demos_path)
    mx, sx, my, sy = X.mean(0), X.std(0) + 1e-6, Y.mean(0), Y.std(0) + 1e-6
    nn = mb.NearestNeighbour(torch.as_tensor((X - mx) / sx, dtype=torch.float32),
                             torch.as_tensor((Y - my) / sy, dtype=torch.float32))
    demo = sorted(read_demos(demos_path)[0], key=lambda d: d["seed"])[0]
    row = policy_handover.takeover(mb.MLPPolicy(nn, (mx, sx, my, sy)), demo, 0.9, 500)
    # the lookup returns the demonstration's own next targets, so it replays the demonstration
    assert row["success"] and row["steps"] == row["demo_steps_left"]
    assert row["first_targets_error"] < 1e-3


def test_the_relative_metric_picks_the_window_whose_pusher_sits_alike_against_the_blocks():
    # two training windows: A has the blocks where the query has them but the pusher 40 units
    # off; B has blocks and pusher all shifted by 30 units, so the pusher sits against the
    # blocks exactly as in the query. The plain metric picks A, the relative one B.
    base = np.zeros(30)
    base[:28] = np.arange(28.0)
    a, b = base.copy(), base + 30.0
    a[28:30] += 40.0
    far = base + 200.0  # a third window that widens the spreads
    X = np.stack([np.r_[w, w] for w in (a, b, far)])
    Y = np.array([[1.0] * 8, [2.0] * 8, [3.0] * 8])
    mx, sx = X.mean(0), X.std(0) + 1e-6
    xt = torch.as_tensor((X - mx) / sx, dtype=torch.float32)
    q = torch.as_tensor(((np.r_[base, base] - mx) / sx)[None], dtype=torch.float32)
    assert float(mb.NearestNeighbour(xt, torch.as_tensor(Y))(q)[0, 0]) == 1.0
    assert float(mb.NearestNeighbour(xt, torch.as_tensor(Y), 4.0, (mx, sx))(q)[0, 0]) == 2.0
    rel = mb.pusher_relative(X[:1])
    assert rel.shape == (1, 56) and rel[0, 0] == 0.0 - 40.0 and rel[0, 27] == 27.0 - 40.0
    try:
        mb.NearestNeighbour(xt, torch.as_tensor(Y), 2.0)
    except ValueError as e:
        assert "needs the inputs' stats" in str(e)
    else:
        raise AssertionError("a relative metric without stats was accepted")


def test_the_mlp_with_relative_inputs_reads_each_keypoint_against_the_pusher():
    X = np.random.default_rng(0).normal(size=(40, 60)) * 100.0
    mx, sx = X.mean(0), X.std(0) + 1e-6
    xt = torch.as_tensor((X - mx) / sx, dtype=torch.float32)
    net = mb.make_net(((mx, sx), xt))
    feats = net[0](xt).numpy()
    rel = mb.pusher_relative(X)
    assert feats.shape == (40, 116) and np.allclose(feats[:, :60], xt.numpy())
    assert np.allclose(feats[:, 60:], (rel - rel.mean(0)) / (rel.std(0) + 1e-6), atol=1e-4)
    assert tuple(net(xt).shape) == (40, 2 * mb.K) and tuple(mb.make_net()(xt).shape) == (40, 2 * mb.K)


def test_bad_takeover_arguments_are_one_line(tmp_path, capsys):
    import pytest

    assert mb.main(["--takeover-fraction", "1.0"]) == 2
    assert "--takeover-fraction must lie in [0, 1)" in capsys.readouterr().err
    assert mb.main(["--takeover-limit", "0"]) == 2
    assert "--takeover-limit be >= 1" in capsys.readouterr().err
    for bad in ("-0.5", "nan"):
        assert mb.main(["--relative-weight", bad]) == 2
        assert f"--relative-weight = {float(bad)}: expected a number >= 0" in capsys.readouterr().err
    assert mb.main(["--takeover-demos", str(tmp_path / "none.hdf5")]) == 2
    assert "none.hdf5: no such file" in capsys.readouterr().err
    assert mb.main(["--frame", "block", "--targets", "absolute"]) == 2
    assert "--frame block puts the targets in the block's frame" in capsys.readouterr().err
    assert mb.main(["--frame", "block", "--relative-weight", "1"]) == 2
    assert "with --frame block the MLP's inputs are already relative to the block" in capsys.readouterr().err
    assert mb.main(["--tabu", "8"]) == 2  # the MLP retrieves nothing
    assert "--tabu = 8: expected an integer >= 0, with --model nn" in capsys.readouterr().err
    assert mb.main(["--model", "nn", "--tabu", "-1"]) == 2
    assert "--tabu = -1: expected an integer >= 0" in capsys.readouterr().err
    for bad in ("-1", "nan", "inf"):
        assert mb.main(["--model", "nn", "--noise", bad]) == 2
        assert f"--noise = {float(bad)}: expected a number >= 0 (sim units)" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        mb.main(["--targets", "polar"])
    assert e.value.code == 2 and "invalid choice: 'polar'" in capsys.readouterr().err


def test_the_block_frame_lookup_carries_the_targets_over_with_the_block():
    import math

    from policy.pushl.task import observation_from_state

    # one training window: the pusher beside L0, its 4 targets along L0's x axis
    p0, p1 = np.array([200.0, 200.0, 0.0]), np.array([400.0, 400.0, 1.0])
    s = observation_from_state(np.r_[p0, p1, 200.0, 180.0])
    X = np.r_[s, s][None]
    A = np.array([[[210.0 + 5 * k, 180.0] for k in range(mb.K)]])
    Fx, Fy, Fj = mb.framed_windows(X, A)
    assert Fx.shape == (1, 65) and Fj.tolist() == [0]
    stats = (X.mean(0), np.ones(60), np.zeros(2 * mb.K), np.ones(2 * mb.K))
    nn = mb.NearestNeighbour(torch.zeros(1, 60), torch.as_tensor(Fy, dtype=torch.float32))
    # the query: L0 turned by 0.5 rad about its origin, the pusher turned with it
    q0 = p0 + np.array([0.0, 0.0, 0.5])
    c, s_ = math.cos(0.5), math.sin(0.5)
    pusher = p0[:2] + np.array([[c, -s_], [s_, c]]) @ np.array([0.0, -20.0])
    pol = mb.make_policy(nn, stats, True, "block", (Fy, Fj))
    pol.reset()
    first = pol.act(observation_from_state(np.r_[q0, p1, pusher]))
    want = p0[:2] + np.array([[c, -s_], [s_, c]]) @ np.array([10.0, -20.0])
    assert np.allclose(first, want, atol=1e-6)
    # carried over as an offset from the pusher instead, the target does not turn with the block
    plain = mb.make_policy(mb.NearestNeighbour(torch.zeros(1, 60), torch.as_tensor(A.reshape(1, -1) - np.tile(s[28:30], mb.K))),
                           stats, True)
    plain.reset()
    assert np.allclose(plain.act(observation_from_state(np.r_[q0, p1, pusher])), pusher + [10.0, 0.0])


def test_the_block_frame_mlp_trains_on_the_framed_inputs_and_plans_in_the_world():
    from policy.pushl.task import observation_from_state

    X, Y, _ = mb.windows(ROOT / "fixtures/demos/pushl_expert_plan_starts_1223_15.hdf5", "absolute")
    Fx, Fy, _ = mb.framed_windows(X[:500], Y[:500].reshape(-1, mb.K, 2))
    mx, sx, my, sy = Fx.mean(0), Fx.std(0) + 1e-6, Fy.mean(0), Fy.std(0) + 1e-6
    torch.manual_seed(0)
    net, steps = mb.train_mlp(torch.as_tensor((Fx - mx) / sx, dtype=torch.float32),
                              torch.as_tensor((Fy - my) / sy, dtype=torch.float32), 0.02)
    assert steps > 0 and net[0].in_features == 65
    pol = mb.make_policy(net, (mx, sx, my, sy), True, "block")
    pol.reset()
    s = observation_from_state(np.r_[200.0, 200.0, 0.3, 350.0, 330.0, -1.0, 180.0, 190.0])
    first = pol.act(s)
    # the plan comes back in the world, near the block it pushes (not near the frame's origin)
    assert first.shape == (2,) and np.linalg.norm(first - s[28:30]) < 150.0


def test_the_lookup_index_skips_excluded_windows_for_the_next_nearest():
    xt = torch.tensor([[0.0] * 60, [1.0] * 60, [3.0] * 60])
    nn = mb.NearestNeighbour(xt, torch.arange(3.0)[:, None].repeat(1, 2 * mb.K))
    q = torch.full((2, 60), 0.2)
    assert nn.index(q).tolist() == [0, 0]
    assert nn.index(q, exclude={0}).tolist() == [1, 1]
    assert nn.index(q, exclude={0, 1}).tolist() == [2, 2]
    assert nn.index(q, exclude={0, 1, 2}).tolist() == [0, 0]  # all excluded: the nearest after all


def test_the_tabu_list_breaks_a_lookup_that_comes_back_to_the_same_state():
    # one observation repeated for ever (a stalled episode): without the tabu list the
    # lookup retrieves the same window at every plan; with M = 2 it cycles through the three
    # nearest, and a reset forgets the list
    xt = torch.tensor([[0.0] * 60, [1.0] * 60, [2.0] * 60, [9.0] * 60])
    Y = torch.arange(4.0)[:, None].repeat(1, 2 * mb.K)  # window i's targets: offsets of i units
    nn = mb.NearestNeighbour(xt, Y)
    stats = (np.zeros(60), np.ones(60), np.zeros(2 * mb.K), np.ones(2 * mb.K))
    obs = np.zeros(30)

    def plans(pol, n):
        pol.reset()
        return [float(pol.act(obs)[0]) for _ in range(4 * n)][:: mb.K]

    assert plans(mb.make_policy(nn, stats), 4) == [0.0, 0.0, 0.0, 0.0]
    tabu = mb.make_policy(nn, stats, tabu=2)
    assert plans(tabu, 5) == [0.0, 1.0, 2.0, 0.0, 1.0]
    assert plans(tabu, 1) == [0.0]  # reset cleared the list
    import pytest

    with pytest.raises(ValueError, match="only the lookup"):
        mb.make_policy(Recorder(), stats, tabu=2)


def test_target_noise_is_drawn_per_plan_from_the_episode_seed():
    xt = torch.zeros(1, 60)
    nn = mb.NearestNeighbour(xt, torch.zeros(1, 2 * mb.K))  # every plan: the pusher's own position
    stats = (np.zeros(60), np.ones(60), np.zeros(2 * mb.K), np.ones(2 * mb.K))
    obs = np.zeros(30)

    def targets(pol):
        pol.reset()
        return np.array([pol.act(obs) for _ in range(4 * 50)])

    assert np.all(targets(mb.make_policy(nn, stats)) == 0.0)
    a = targets(mb.make_policy(nn, stats, noise=3.0, seed=7))
    assert np.array_equal(a, targets(mb.make_policy(nn, stats, noise=3.0, seed=7)))  # the seed fixes the draws
    assert not np.array_equal(a, targets(mb.make_policy(nn, stats, noise=3.0, seed=8)))
    assert 2.5 < a.std() < 3.5 and abs(a.mean()) < 0.5  # N(0, 3^2) per target and axis, sim units


def test_the_json_lists_every_closed_loop_episode(capsys):
    demos = str(ROOT / "fixtures/demos/pushl_expert_plan_starts_1223_15.hdf5")
    assert mb.main(["--model", "nn", "--demos", demos, "--heldout", demos, "--seeds", "5000-5001", "--workers", "1",
                    "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    eps = out["episodes"]
    assert [e["seed"] for e in eps] == [5000, 5001]
    assert out["success_rate"] == sum(e["success"] for e in eps) / 2
    assert out["mean_score"] == sum(e["score"] for e in eps) / 2
    assert all(1 <= e["steps"] <= 500 and 0.0 <= e["final_coverage"] <= 1.0 for e in eps)
