"""The MLP / nearest-neighbour baseline's closed-loop wrapper sees what it was trained on."""

from __future__ import annotations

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


def test_bad_takeover_arguments_are_one_line(tmp_path, capsys):
    import pytest

    assert mb.main(["--takeover-fraction", "1.0"]) == 2
    assert "--takeover-fraction must lie in [0, 1)" in capsys.readouterr().err
    assert mb.main(["--takeover-limit", "0"]) == 2
    assert "--takeover-limit be >= 1" in capsys.readouterr().err
    assert mb.main(["--takeover-demos", str(tmp_path / "none.hdf5")]) == 2
    assert "none.hdf5: no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        mb.main(["--targets", "polar"])
    assert e.value.code == 2 and "invalid choice: 'polar'" in capsys.readouterr().err
