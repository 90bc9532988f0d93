"""Takeovers: `continue_episode` from a reached state, `DiffusionPolicy.prime`, and the
handover benchmark's takeover point and arguments."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from policy.diffusion.runtime import load_policy_from_checkpoint
from policy.pushl.env import PushLEnv
from policy.pushl.evaluate import continue_episode, run_episode

from test_policy_train import TINY, tiny_checkpoint  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import policy_handover  # noqa: E402

torch.set_num_threads(1)


class Line:
    """A deterministic policy: the pusher's target moves +3 units in u per step."""

    def reset(self) -> None:
        pass

    def act(self, obs, env):
        return np.asarray(obs[28:30]) + np.array([3.0, 0.0])


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("handover"), TINY)


def test_an_episode_split_at_a_takeover_is_the_same_episode():
    whole = run_episode(Line(), PushLEnv(), seed=1234, max_steps=30)
    env = PushLEnv.replayed(whole.init_state, whole.actions[:12])
    rest = continue_episode(Line(), env, max_steps=18)
    assert rest.steps == 18 and whole.steps == 30
    assert np.allclose(rest.states, whole.states[12:], atol=1e-6)
    assert np.allclose(rest.actions, whole.actions[12:], atol=1e-6)
    # run_episode records the state before settling (what replayed() expects); a takeover its own first state
    assert np.allclose(rest.init_state, whole.states[12], atol=1e-9)


def test_prime_sets_the_history_a_takeover_plans_from(ckpt):
    pol = load_policy_from_checkpoint(ckpt)
    o_prev, o_now = np.full(30, 100.0), np.full(30, 120.0)
    pol.prime(o_prev[None])
    pol.act(o_now)
    hist = np.stack(pol.history)
    assert hist.shape == (2, 30) and np.allclose(hist[0], 100.0) and np.allclose(hist[1], 120.0)
    # without priming, the first observation is repeated (an episode's start)
    pol.reset()
    pol.act(o_now)
    assert np.allclose(np.stack(pol.history), 120.0)
    # priming drops a plan in progress: the next act plans again
    n = len(pol.latencies_ms)
    pol.prime(np.stack([o_prev, o_prev, o_prev]))
    pol.act(o_now)
    assert len(pol.latencies_ms) == n + 1 and np.allclose(np.stack(pol.history)[0], 100.0)


def test_takeover_step_leaves_the_policy_at_least_one_step():
    assert policy_handover.takeover_step(200, 0.0) == 0
    assert policy_handover.takeover_step(200, 0.5) == 100
    assert policy_handover.takeover_step(200, 0.999) == 199
    assert policy_handover.takeover_step(7, 0.9) == 6


def test_bad_fractions_and_paths_are_refused(capsys, tmp_path):
    import argparse

    assert policy_handover.parse_fractions("0, 0.5,0.9") == [0.0, 0.5, 0.9]
    for bad in ("1.0", "-0.1", "x", ""):
        with pytest.raises(argparse.ArgumentTypeError, match="--fractions"):
            policy_handover.parse_fractions(bad)
    assert policy_handover.main(["--checkpoint", str(tmp_path / "no.pt")]) == 2
    assert "--checkpoint" in capsys.readouterr().err


def test_bad_files_and_values_get_one_line_and_exit_2(ckpt, tmp_path, capsys):
    bad = tmp_path / "bad.hdf5"
    bad.write_text("not hdf5")
    cases = [
        (["--demos", str(bad)], "not an HDF5 file"),
        (["--temperature", "nan"], "--temperature nan: expected a finite number >= 0"),
        (["--limit", "0"], "--limit 0: expected an integer >= 1"),
        (["--eta", "2"], "--eta 2.0: expected a number in [0, 1]"),
    ]
    for extra, msg in cases:
        assert policy_handover.main(["--checkpoint", str(ckpt), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert msg in err and len(err.splitlines()) == 1
    assert policy_handover.main(["--checkpoint", str(bad)]) == 2
    assert "cannot be read as a torch checkpoint" in capsys.readouterr().err


def test_a_takeover_row_from_an_episode(ckpt):
    ep = run_episode(Line(), PushLEnv(), seed=1234, max_steps=20)
    obs = ep.observations[:-1]
    demo = {"seed": 1234, "init_state": ep.init_state, "actions": ep.actions,
            "keypoints": obs[:, :28], "agent_pos": obs[:, 28:30]}
    row = policy_handover.run_takeover((str(ckpt), demo, 0.5, 30))
    assert row["k"] == 10 and row["demo_steps_left"] == 10
    assert 1 <= row["steps"] <= 20 and 0.0 <= row["max_reward"] <= 1.0
    assert row["first_targets_error"] >= 0.0 and 0.0 <= row["coverage_at_takeover"] <= 1.0
    # the same episode split by hand: the policy's first targets against the episode's own
    assert policy_handover.run_takeover((str(ckpt), demo, 0.5, 30))["first_targets_error"] == pytest.approx(
        row["first_targets_error"])


def test_summary_counts_per_checkpoint_and_fraction():
    rows = [{"checkpoint": "a.pt", "fraction": f, "success": s, "max_reward": m, "reward_at_takeover": 0.5,
             "demo_steps_left": 20, "steps": n, "block_left_arena": False, "coverage_at_takeover": 0.5,
             "final_coverage": c, "first_targets_error": e}
            for f, s, m, n, c, e in ((0.9, True, 1.0, 30, 0.95, 3.0), (0.9, False, 0.6, 50, 0.2, 9.0),
                                     (0.5, False, 0.4, 100, 0.5, None))]
    t = policy_handover.summarize(rows)
    assert [(r["fraction"], r["episodes"], r["successes"]) for r in t] == [(0.5, 1, 0), (0.9, 2, 1)]
    assert t[1]["success_rate"] == 0.5 and t[1]["mean_score"] == pytest.approx(0.8)
    assert t[1]["mean_steps_success"] == 30 and t[0]["mean_steps_success"] is None
    assert t[1]["median_first_targets_error"] == 6.0 and t[0]["median_first_targets_error"] is None
    assert t[1]["ended_below_takeover_coverage"] == 1 and t[0]["ended_below_takeover_coverage"] == 0


def test_open_loop_errors_plan_once_at_the_takeover_step(ckpt, capsys):
    ep = run_episode(Line(), PushLEnv(), seed=1234, max_steps=20)
    obs = ep.observations[:-1]
    demo = {"seed": 1234, "init_state": ep.init_state, "actions": ep.actions,
            "keypoints": obs[:, :28], "agent_pos": obs[:, 28:30]}
    r = policy_handover.open_loop_errors(str(ckpt), [demo, demo], 0.5)
    assert r["windows"] == 2 and len(r["target_error_median"]) == 4
    # hold: the Line policy's targets run 3 units per step ahead of a pusher that lags them
    k = policy_handover.takeover_step(20, 0.5)
    want = np.linalg.norm(obs[k, 28:30] - ep.actions[k])
    assert r["hold_error_median"][0] == pytest.approx(want)
    assert all(e >= 0 for e in r["target_error_median"])


def test_offset_expert_shifts_each_plan_by_one_offset():
    from policy.pushl.policy import load_expert

    def actions(pol, steps=10):
        env = PushLEnv()
        obs, _ = env.reset(seed=1234)
        pol.reset()
        out, planned = [], []
        for _ in range(steps):
            a = pol.act(obs, env)
            out.append(a)
            planned.append(getattr(pol, "expert", pol).planned)
            obs, *_ = env.step(a)
        return np.array(out), planned

    ref, planned = actions(load_expert("expert", replan_every=4))
    assert planned[:5] == [True, False, False, False, True]
    zero = policy_handover.OffsetExpert(0.0)
    zero.seed_episode(1)
    assert np.array_equal(actions(zero)[0], ref)  # sigma 0 is the expert
    noisy = policy_handover.OffsetExpert(5.0)
    noisy.seed_episode(1)
    got, _ = actions(noisy, 1)
    first = np.random.default_rng(1).normal(size=2) * 5.0  # the first plan's offset, from the episode seed
    assert np.allclose(got[0] - ref[0], first)


def test_expert_noise_arguments(capsys):
    assert policy_handover.main([]) == 2
    assert "at least one --checkpoint or --expert-noise" in capsys.readouterr().err
    assert policy_handover.main(["--expert-noise", "0,-2"]) == 2
    assert "each sigma must lie in [0, 100]" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        policy_handover.main(["--expert-noise", "0,nan"])
    assert e.value.code == 2 and "--expert-noise" in capsys.readouterr().err
    assert policy_handover.main(["--expert-noise", "2", "--open-loop"]) == 2
    assert "--open-loop compares checkpoints' plans" in capsys.readouterr().err


def test_takeover_window_is_clipped_to_the_demonstration_as_a_training_window():
    obs = np.arange(10, dtype=float)[:, None] * np.ones((1, 30))
    w, k = policy_handover.takeover_window(obs, 0.0, 2, 4, 2)
    assert k == 0 and w[:, 0].tolist() == [0.0, 0.0]  # the first observation repeated at the start
    w, k = policy_handover.takeover_window(obs, 0.9, 2, 4, 8)
    assert k == 6 and w[:, 0].tolist() == [5.0, 6.0, 7.0, 8.0, 9.0, 9.0, 9.0, 9.0]  # k <= T - T_a, end repeated
