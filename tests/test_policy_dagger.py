"""DAgger collection: window layout from the exact state, test seeds refused, the file, the
trainer drawing demonstration and collected windows, fine-tuning, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from policy.diffusion.checkpoint import load_checkpoint
from policy.diffusion.collected import load_collected
from policy.diffusion.dataset import WindowSampler, load_demonstrations, turn_about_goal_centre
from policy.diffusion.runtime import load_policy_from_checkpoint
from policy.diffusion.trainer import train
from policy.pushl.dagger import collect, expert_continuation
from policy.pushl.env import PushLEnv
from policy.pushl.policy import load_expert
from s2r.cli import main
from s2r.core.errors import ConfigError, S2RError

from test_policy_train import FAST, TINY, write_demos  # noqa: E402  (tests folder is on sys.path under pytest)

torch.set_num_threads(1)
SHORT = {**TINY, "T_p": 8}  # a window of 8 steps: 7 expert targets per label (cheap)


@pytest.fixture(scope="module")
def setup(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("dagger")
    demos = write_demos(d / "demos.hdf5", episodes=2, T=25)
    train(demos, "ours", d / "run", steps=3, batch_size=8, policy_overrides=SHORT, train_overrides=FAST,
          evaluator=None, progress=False)
    ckpt = d / "run" / "last.pt"
    res = collect(ckpt, [6000, 6001], d / "c.hdf5", max_steps=6, progress=False)
    return {"dir": d, "demos": demos, "ckpt": ckpt, "collected": d / "c.hdf5", "res": res}


def test_windows_are_the_policy_history_then_the_exact_expert_continuation(setup):
    c = load_collected(setup["collected"])
    T_s, T_p = c.attrs["T_s"], c.attrs["T_p"]
    assert (T_s, T_p, c.attrs["T_a"]) == (2, 8, 4) and c.attrs["expert"] == "expert" and c.attrs["replan_every"] == 4
    ro = c.rollouts
    assert ro["seed"].tolist() == [6000, 6001] and c.step.tolist() == [0, 4, 0, 4] and len(c) == 4
    ends = ro["episode_ends"]
    pol = load_policy_from_checkpoint(setup["ckpt"])
    for e in range(2):
        acts = ro["actions"][(ends[e - 1] if e else 0):ends[e]]
        assert len(acts) == ro["steps"][e] == 6
        # the policy, fed the replayed observations, acts as in the rollout and plans from the stored history
        env = PushLEnv()
        obs, _ = env.reset(state=ro["init_state"][e])
        pol.reset()
        observed = []
        for t, a in enumerate(acts):
            observed.append(obs.astype(np.float32))
            assert np.array_equal(pol.act(obs), a)
            if t % 4 == 0:
                w = int(np.flatnonzero((c.episode == e) & (c.step == t))[0])
                assert np.array_equal(c.states[w, :T_s], np.stack(pol.history))  # as the policy saw them
                assert c.valid[w, :T_s].tolist() == [t >= 1, True]
                if t >= 1:
                    assert np.array_equal(c.actions[w, 0], a_prev.astype(np.float32))  # the policy's own action
                # the expert, from an exact copy of the episode's env at step t, gives the stored continuation
                probe = PushLEnv.replayed(ro["init_state"][e], acts[:t])
                assert np.array_equal(probe.save(), env.save())
                S, A = expert_continuation(probe, load_expert("expert", replan_every=4), T_p - T_s + 1)
                m = len(S)
                assert np.array_equal(c.states[w, T_s - 1 : T_s - 1 + m], S)
                assert np.array_equal(c.actions[w, T_s - 1 : T_s - 1 + m], A.astype(np.float32))
                assert c.expert[w].tolist() == [False] + [True] * (T_p - 1)
            a_prev = a
            obs, *_ = env.step(a)


def test_replayed_env_continues_bit_for_bit():
    """A replayed copy (contact caches rebuilt) continues exactly as the episode's env."""
    env = PushLEnv()
    obs, info = env.reset(seed=6000)
    ex = load_expert("expert", replan_every=4)
    ex.reset()
    acts = []
    for _ in range(40):  # the expert reaches and pushes a block
        a = ex.act(obs, env)
        obs, *_ = env.step(a)
        acts.append(a)
    copy_ = PushLEnv.replayed(info["init_state"], acts)
    assert copy_.steps == 40 and np.array_equal(copy_.save(), env.save())
    for _ in range(12):  # the episode's env goes on with the expert; the copy gets the same targets
        a = ex.act(obs, env)
        obs, *_ = env.step(a)
        assert np.array_equal(copy_.step(a)[0], obs)


def test_test_seeds_are_refused(setup, tmp_path):
    with pytest.raises(S2RError, match="test seed"):
        collect(setup["ckpt"], [5, 100049], tmp_path / "x.hdf5", max_steps=2, progress=False)
    assert not (tmp_path / "x.hdf5").exists()


def test_file_does_not_depend_on_the_worker_count(setup, tmp_path):
    res = collect(setup["ckpt"], [6000, 6001], tmp_path / "w2.hdf5", max_steps=6, workers=2, progress=False)
    assert res["fingerprint"] == setup["res"]["fingerprint"] and res["windows"] == 4
    a, b = load_collected(setup["collected"]), load_collected(tmp_path / "w2.hdf5")
    assert np.array_equal(a.rollouts["actions"], b.rollouts["actions"])


def test_sampler_serves_collected_windows_as_stored(setup):
    d = load_demonstrations(setup["demos"])
    c = load_collected(setup["collected"])
    ws = WindowSampler(d, T_p=8, T_s=2, T_a=4, extra=[c])
    n = ws.n_demo
    assert len(ws) == n + len(c) and ws.source_of(np.array([0, n - 1, n, n + 3])).tolist() == [0, 0, 1, 1]
    which = torch.tensor([n + 2, 0, n])
    S, A, V = ws.get(which)
    assert torch.equal(S[0], torch.as_tensor(c.states[2])) and torch.equal(V[2], torch.as_tensor(c.valid[0]))
    S0, A0, V0 = ws.get(torch.tensor([0]))
    assert torch.equal(S[1], S0[0]) and torch.equal(A[1], A0[0])
    # rot180 turns a collected window exactly when its turned copy stays within the walls
    aug = WindowSampler(d, T_p=8, T_s=2, T_a=4, augment="rot180", extra=[c])
    St, At, _ = aug.get(torch.arange(n, n + len(c)), torch.ones(len(c), dtype=torch.bool))
    for i in range(len(c)):
        ts = turn_about_goal_centre(c.states[i])
        if aug.extra_turnable[i]:
            assert np.allclose(St[i].numpy(), ts)
        else:
            assert torch.equal(St[i], torch.as_tensor(c.states[i]))


def test_extra_fraction_sets_the_share_of_collected_windows(setup):
    d = load_demonstrations(setup["demos"])
    c = load_collected(setup["collected"])
    n_all = WindowSampler(d, T_p=8, T_s=2, T_a=4, extra=[c])
    g = torch.Generator().manual_seed(0)
    uniform = n_all.source_of(n_all.sample_indexed(20000, g)[0].numpy()).mean()
    assert abs(uniform - len(c) / len(n_all)) < 0.02  # by window count
    half = WindowSampler(d, T_p=8, T_s=2, T_a=4, extra=[c], extra_fraction=0.5)
    which = half.sample_indexed(20000, torch.Generator().manual_seed(0))[0].numpy()
    assert abs(half.source_of(which).mean() - 0.5) < 0.02
    assert which.min() >= 0 and which.max() < len(half)
    with pytest.raises(ConfigError, match="extra_fraction"):
        from policy.diffusion.config import TrainConfig
        TrainConfig(extra_fraction=1.0).validate()


def test_training_on_both_sources_and_fine_tuning(setup, tmp_path):
    kw = dict(batch_size=16, train_overrides=FAST, evaluator=None, progress=False)
    c = load_collected(setup["collected"])
    tr = train(setup["demos"], "ours", tmp_path / "ft", steps=6, init=setup["ckpt"], extra_data=[setup["collected"]],
               policy_overrides=SHORT, **kw)
    ck = load_checkpoint(tmp_path / "ft" / "last.pt")
    ds = ck["dataset"]
    assert ds["extra"][0]["fingerprint"] == c.fingerprint and ds["extra"][0]["windows"] == 4
    assert ds["windows"] == {"demos": tr.windows.n_demo, "extra": [4]}
    assert sum(ds["sampled"]) == 6 * 16 and min(ds["sampled"]) > 0  # both sources drawn
    init = load_checkpoint(setup["ckpt"])
    assert ck["normalizers"] == init["normalizers"]  # fine-tuning keeps the normalisers
    assert ck["init_from"]["path"] == str(setup["ckpt"]) and ck["init_from"]["step"] == 3 and ck["step"] == 6
    # plain resume needs the same extra files; grown data needs --init into a new folder
    with pytest.raises(ConfigError, match=r"trained with 1 extra file\(s\) \(--extra-data, then --extra-demos\), given 0"):
        train(setup["demos"], "ours", tmp_path / "ft", steps=8, resume=True, **kw)
    tr2 = train(setup["demos"], "ours", tmp_path / "ft", steps=8, resume=True, extra_data=[setup["collected"]], **kw)
    assert tr2.step == 8 and tr2.init_from["step"] == 3 and int(tr2.sampled.sum()) == 8 * 16
    with pytest.raises(ConfigError, match="--init starts a new run"):
        train(setup["demos"], "ours", tmp_path / "ft", steps=8, init=setup["ckpt"], **kw)
    with pytest.raises(ConfigError, match="not an s2r.dagger file .*pass it as --data"):
        train(setup["demos"], "ours", tmp_path / "x", steps=2, extra_data=[setup["demos"]], **kw)
    with pytest.raises(ConfigError, match="T_p = 8, the policy trained here has T_p = 16"):
        train(setup["demos"], "ours", tmp_path / "y", steps=2, extra_data=[setup["collected"]],
              policy_overrides=TINY, **kw)


def test_collect_cli_json(setup, tmp_path, capsys):
    out = tmp_path / "cli.hdf5"
    assert main(["policy", "collect", "--checkpoint", str(setup["ckpt"]), "--seeds", "6002", "--max-steps", "1",
                 "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert (res["episodes"], res["windows"], res["labels"]) == (1, 1, 1) and res["expert_targets_per_label"] == 7
    assert res["label_seconds"] > 0 and res["seconds_per_label"] > 0 and "successes" in res
    assert load_collected(out).attrs["seeds"] == [6002]


def test_collect_on_independent_angle_starts(setup, tmp_path, capsys):
    """--starts independent-angles: each rollout starts at that seed's independent-angle state,
    recorded in the file; seeds <= 50 and unknown values are refused before any rollout."""
    from policy.pushl.task import independent_angles_state, reset_state

    out = tmp_path / "ia.hdf5"
    assert main(["policy", "collect", "--checkpoint", str(setup["ckpt"]), "--seeds", "6002", "--max-steps", "1",
                 "--starts", "independent-angles", "--out", str(out), "--json"]) == 0
    c = load_collected(out)
    assert c.attrs["starts"] == "independent-angles" and load_collected(setup["collected"]).attrs["starts"] == "seed"
    init = c.rollouts["init_state"][0]
    assert np.array_equal(init, independent_angles_state(6002)) and init[2] != init[5]
    assert not np.array_equal(init, reset_state(6002))
    with pytest.raises(S2RError, match="seeds > 50"):
        collect(setup["ckpt"], [50, 6000], tmp_path / "w.hdf5", max_steps=1, progress=False,
                starts="independent-angles")
    with pytest.raises(S2RError, match="--starts must be one of"):
        collect(setup["ckpt"], [6000], tmp_path / "w.hdf5", max_steps=1, progress=False, starts="corners")
    assert not (tmp_path / "w.hdf5").exists()
