"""The open-loop benchmark judges a checkpoint of either frame in the world frame, sim units."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from policy.diffusion.runtime import load_policy_from_checkpoint
from policy.diffusion.dataset import load_demonstrations

from test_policy_train import FAST, TINY, tiny_checkpoint, write_demos  # noqa: E402
from policy.diffusion.trainer import train  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.append(str(ROOT / "benchmarks"))
import policy_open_loop  # noqa: E402

torch.set_num_threads(1)
DEMOS = ROOT / "fixtures/demos/pushl_expert_plan_starts_1223_15.hdf5"


@pytest.fixture(scope="module")
def block_ckpt(tmp_path_factory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("ol_block"), {**TINY, "frame": "block", "goal_condition": True})


def _run(capsys, *args: str) -> dict:
    assert policy_open_loop.main([*args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_block_frame_errors_are_the_world_frame_plans_against_the_demo(block_ckpt, capsys):
    """The reported median is the one of |plan - demo action| with the policy's own world-frame
    plans (one sample a window, the benchmark's seed), so a block-frame plan is turned back."""
    res = _run(capsys, str(block_ckpt), "--demos", str(DEMOS), "--episodes", "2", "--every", "8")
    row = res["policies"][0]
    demos = load_demonstrations(DEMOS)
    obs, idx, _ = policy_open_loop._windows(demos.states, demos.episode_ends, 2, 4, 8, 2)
    assert res["windows"] == len(idx) > 4 and res["candidates"] == 1
    pol = load_policy_from_checkpoint(block_ckpt, diffusion={"candidates": 1})
    with torch.inference_mode():
        plans = pol.model.plan_actions(torch.as_tensor(obs), pol.state_norm, pol.action_norm,
                                       torch.Generator().manual_seed(0)).numpy()
    err = np.linalg.norm(plans - demos.actions[idx[:, None] + np.arange(4)], axis=-1)
    assert row["actions"]["median"] == pytest.approx(list(np.median(err, axis=0)), rel=1e-5)
    assert len(row["pusher"]["median"]) == 4 and np.isfinite(row["keypoints_at_T_a_median"])


def test_ranked_candidates_give_the_closed_loop_pick(block_ckpt, capsys):
    res = _run(capsys, str(block_ckpt), "--demos", str(DEMOS), "--episodes", "1", "--every", "8", "--candidates", "3")
    row = res["policies"][0]
    assert res["candidates"] == 3 and "pusher" not in row and len(row["actions"]["median"]) == 4
    pol = load_policy_from_checkpoint(block_ckpt, diffusion={"candidates": 3})
    demos = load_demonstrations(DEMOS)
    obs, idx, _ = policy_open_loop._windows(demos.states, demos.episode_ends, 2, 4, 8, 1)
    with torch.inference_mode():
        plans = pol.model.plan_actions(torch.as_tensor(obs), pol.state_norm, pol.action_norm,
                                       torch.Generator().manual_seed(0)).numpy()
    err = np.linalg.norm(plans - demos.actions[idx[:, None] + np.arange(4)], axis=-1)
    assert row["actions"]["median"] == pytest.approx(list(np.median(err, axis=0)), rel=1e-5)


def test_plan_world_keeps_every_candidate_and_plan_actions_ranks_them(block_ckpt):
    pol = load_policy_from_checkpoint(block_ckpt, diffusion={"candidates": 4})
    demos = load_demonstrations(DEMOS)
    obs = torch.as_tensor(policy_open_loop._windows(demos.states, demos.episode_ends, 2, 4, 20, 1)[0][:3])
    m, sn, an = pol.model, pol.state_norm, pol.action_norm
    with torch.inference_mode():
        out = m.plan_world(obs, sn, an, torch.Generator().manual_seed(5))
        picked = m.plan_actions(obs, sn, an, torch.Generator().manual_seed(5))
    assert out["per_obs"] == 4 and out["actions"].shape == (12, 4, 2) and out["states"].shape == (12, 16, 30)
    # the plans' states are world-frame: the inpainted current step comes back as the observation
    current = obs.repeat_interleave(4, dim=0)[:, -1].double()
    assert torch.allclose(out["states"][:, 1].double(), current, atol=1e-3)
    d = m.final_goal_distance(out["states"]).reshape(3, 4)
    assert torch.equal(picked, out["actions"].reshape(3, 4, 4, 2)[torch.arange(3), torch.as_tensor(d.argmin(1))])


def test_refusals_name_the_option(block_ckpt, tmp_path, capsys):
    assert policy_open_loop.main([str(block_ckpt), "--demos", str(DEMOS), "--candidates", "0"]) == 2
    assert "--candidates must be >= 1, got 0" in capsys.readouterr().err
    demos = write_demos(tmp_path / "demos.hdf5", episodes=2, T=25)
    train(demos, "dp", tmp_path / "dp", steps=2, batch_size=8, policy_overrides={"unet": TINY["unet"]},
          train_overrides=FAST, evaluator=None, progress=False)
    dp = tmp_path / "dp" / "last.pt"
    assert policy_open_loop.main([str(dp), "--demos", str(DEMOS), "--candidates", "2"]) == 2
    assert "--candidates 2 needs a state variant (ours, ours-no-inv) to rank by; dp plans actions only" in \
        capsys.readouterr().err
    # one sample a window is the fit, and dp has it
    assert policy_open_loop.main([str(dp), "--demos", str(DEMOS), "--episodes", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["policies"][0]["variant"] == "dp"


def test_state_errors_skip_windows_whose_horizon_leaves_the_episode(block_ckpt, capsys):
    """With a plan at every step, each episode's last window (t = end - T_a) has no state t + T_a
    of its own: the action errors keep it, the predicted-state errors leave it out (one a
    demonstration), and the last episode's no longer reads past the end of the file."""
    res = _run(capsys, str(block_ckpt), "--demos", str(DEMOS), "--every", "1")
    demos = load_demonstrations(DEMOS)
    episodes = len(demos.episode_ends)
    assert res["windows"] == int((np.diff(np.concatenate([[0], demos.episode_ends])) - 3).sum())
    assert res["policies"][0]["state_windows"] == res["windows"] - episodes
