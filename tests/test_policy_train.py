"""Diffusion policy training: checkpoints, exact resume, dataset fingerprint, overfitting a toy set."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from policy.diffusion.checkpoint import export_checkpoint, load_checkpoint
from policy.diffusion.config import DiffusionConfig, InverseDynamicsConfig, PolicyConfig, TrainConfig, UNetConfig
from policy.diffusion.dataset import WindowSampler, load_demonstrations, turn_about_goal_centre
from policy.diffusion.runtime import load_policy_from_checkpoint
from policy.diffusion.trainer import Trainer, train
from s2r.core.errors import ConfigError

torch.set_num_threads(1)

TINY = {
    "unet": UNetConfig(down_dims=(8, 16), step_embed_dim=16, n_groups=4),
    "inverse": InverseDynamicsConfig(hidden_dims=(32,)),
}
FAST = {"log_every": 5, "checkpoint_every": 10, "snapshot_every": 0, "warmup_steps": 5}


def write_demos(path: Path, episodes: int = 3, T: int = 30, seed: int = 0) -> Path:
    """Pusher following a random-walk target; 'keypoints' = shifted copies of the pusher."""
    rs = np.random.RandomState(seed)
    with h5py.File(path, "w") as f:
        for e in range(episodes):
            a = np.cumsum(rs.randn(T, 2) * 5, axis=0) + 256
            p = np.zeros((T, 2))
            p[0] = a[0]
            for t in range(1, T):
                p[t] = p[t - 1] + 0.5 * (a[t - 1] - p[t - 1])
            g = f.create_group(f"data/demo_{e}")
            g["obs/keypoints"] = np.tile(p, 14) + rs.randn(1, 28) * 20
            g["obs/agent_pos"] = p
            g["actions"] = a
    return path


def tiny_checkpoint(d: Path, policy_overrides: dict | None = None) -> Path:
    """A 2-step ``ours`` run on 2 random-walk demonstrations in folder ``d``: its last.pt
    (for tests that need any loadable checkpoint, not a trained one)."""
    demos = write_demos(d / "demos.hdf5", episodes=2, T=25)
    train(demos, "ours", d / "run", steps=2, batch_size=8, policy_overrides=policy_overrides or TINY,
          train_overrides=FAST, evaluator=None, progress=False)
    return d / "run" / "last.pt"


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> Path:
    return write_demos(tmp_path_factory.mktemp("demos") / "demos.hdf5")


@pytest.fixture(scope="module")
def trained(demo_file, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run")
    train(demo_file, "ours", out, steps=20, batch_size=16, policy_overrides=TINY, train_overrides=FAST, progress=False)
    return out


def test_windows_pad_and_flag_episode_edges(demo_file):
    d = load_demonstrations(demo_file)
    w = WindowSampler(d, T_p=16, T_s=2, T_a=4)
    assert len(w) == 3 * (30 - 16 + 3 + 1 + 1)  # starts -1 .. L - T_p + T_a - 1
    S, A, V = w.get(torch.tensor([0]))
    assert S.shape == (1, 16, 30) and A.shape == (1, 16, 2)
    assert not V[0, 0] and V[0, 1:].all() and torch.equal(S[0, 0], S[0, 1])


def test_turned_demonstration_is_a_push_l_trajectory():
    """Turning a state, its keypoints and the actions by pi about the goal centre gives what
    the simulation does from the turned state (exactly, away from the walls)."""
    from policy.pushl.env import PushLEnv
    from policy.pushl.evaluate import run_episode
    from transforms.blocks import goal_rectangle_centre

    RECT_CENTRE = goal_rectangle_centre()

    class Line:
        def reset(self):
            pass

        def act(self, obs, env):  # push along +u through the blocks, far from the walls
            return np.array([obs[28] + 12.0, obs[29]])

    s0 = np.array([250.0, 230.0, 0.3, 250.0, 320.0, 0.3, 140.0, 250.0])
    r = run_episode(Line(), PushLEnv(), init_state=s0, max_steps=25)
    assert np.linalg.norm(r.states[-1, :2] - s0[:2]) > 20.0  # the push moved L0
    t0 = s0.copy()
    for j in (0, 3, 6):
        t0[j : j + 2] = 2 * RECT_CENTRE - s0[j : j + 2]
    t0[[2, 5]] += np.pi
    env = PushLEnv()
    obs, _ = env.reset(state=t0)
    turned_obs, turned_act = turn_about_goal_centre(r.observations), turn_about_goal_centre(r.actions)
    err = [np.abs(obs - turned_obs[0]).max()]
    for i, a in enumerate(turned_act):
        obs, *_ = env.step(a)
        err.append(np.abs(obs - turned_obs[i + 1]).max())
    assert max(err) < 1e-6


def test_rot180_turns_only_windows_inside_the_arena(tmp_path):
    d = load_demonstrations(write_demos(tmp_path / "d.hdf5", episodes=2, T=30, seed=3))
    # move the second episode next to the u = 5 wall: its turned copy would cross u = 506
    e0 = int(d.episode_ends[0])
    d.states[e0:, 0::2] -= 200.0
    d.actions[e0:, 0] -= 200.0
    plain = WindowSampler(d, T_p=16, T_s=2, T_a=4)
    aug = WindowSampler(d, T_p=16, T_s=2, T_a=4, augment="rot180")
    which = torch.arange(len(aug))
    S0, A0, _ = plain.get(which)
    S1, A1, _ = aug.get(which, torch.ones(len(aug), dtype=torch.bool))
    turned = aug.turnable
    assert 0 < turned.sum() < len(aug)
    assert torch.allclose(S1[turned], torch.as_tensor(turn_about_goal_centre(S0[turned].numpy())))
    assert torch.allclose(A1[turned], torch.as_tensor(turn_about_goal_centre(A0[turned].numpy())))
    assert torch.equal(S1[~turned], S0[~turned])
    assert float(S1[turned].min()) >= 5.0 and float(S1[turned].max()) <= 506.0
    # a window is turnable exactly when its turned copy stays within the walls
    ok = [bool(((turn_about_goal_centre(S0[i].numpy()) >= 5) & (turn_about_goal_centre(S0[i].numpy()) <= 506)).all()
               and ((turn_about_goal_centre(A0[i].numpy()) >= 5) & (turn_about_goal_centre(A0[i].numpy()) <= 506)).all())
          for i in range(len(aug))]
    assert turned.tolist() == ok
    # the normalisers cover the turned windows, so training targets stay in [-1, 1]
    from policy.diffusion.normalizer import Normalizer

    ns = Normalizer.fit(aug.normalizer_data()[0])
    assert float(ns.normalize(S1).abs().max()) <= 1.0 + 1e-5
    with pytest.raises(ConfigError, match="augment = 'flip'"):
        WindowSampler(d, T_p=16, T_s=2, T_a=4, augment="flip")


def test_checkpoint_contents_and_identical_outputs(trained):
    ck = load_checkpoint(trained / "last.pt")
    for key in ("policy_config", "train_config", "normalizers", "ema", "model", "optimizer", "dataset", "rng"):
        assert key in ck
    assert ck["step"] == 20 and ck["dataset"]["fingerprint"].startswith("sha256:")
    obs = np.random.RandomState(0).rand(30) * 512
    p1, p2 = load_policy_from_checkpoint(trained / "last.pt"), load_policy_from_checkpoint(trained / "last.pt")
    a1 = [p1.act(obs) for _ in range(5)]
    a2 = [p2.act(obs) for _ in range(5)]
    assert np.array_equal(np.array(a1), np.array(a2))
    slim = export_checkpoint(trained / "last.pt", trained / "slim.pt")
    assert "optimizer" not in load_checkpoint(slim) and slim.stat().st_size < (trained / "last.pt").stat().st_size
    p3 = load_policy_from_checkpoint(slim)
    assert np.array_equal(np.array([p3.act(obs) for _ in range(5)]), np.array(a1))


def test_resume_continues_exactly(demo_file, tmp_path):
    kw = dict(batch_size=8, policy_overrides=TINY, train_overrides=FAST, progress=False)
    straight = train(demo_file, "dp", tmp_path / "a", steps=20, **kw)
    train(demo_file, "dp", tmp_path / "b", steps=20, stop_at=10, **kw)  # an interrupted run
    resumed = train(demo_file, "dp", tmp_path / "b", steps=20, resume=True, **kw)
    assert resumed.step == 20
    for (k, p), q in zip(straight.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(p, q), k
    for p, q in zip(straight.ema.model.parameters(), resumed.ema.model.parameters()):
        assert torch.equal(p, q)


def test_resume_may_change_only_the_loss_settings(demo_file, tmp_path):
    kw = dict(batch_size=8, train_overrides=FAST, progress=False)
    train(demo_file, "ours", tmp_path / "r", steps=10, policy_overrides=TINY, **kw)
    tr = train(demo_file, "ours", tmp_path / "r", steps=20, resume=True,
               policy_overrides={**TINY, "pusher_loss_weight": 4.0}, **kw)
    assert tr.step == 20 and tr.pcfg.pusher_loss_weight == 4.0
    assert tr.model.entry_weights[28:].tolist() == [4.0, 4.0]
    with pytest.raises(ConfigError, match="unet cannot change"):
        train(demo_file, "ours", tmp_path / "r", steps=30, resume=True,
              policy_overrides={"unet": UNetConfig(down_dims=(16, 32))}, **kw)


def test_resume_applies_bookkeeping_and_refuses_optimisation_changes(demo_file, tmp_path):
    kw = dict(batch_size=8, progress=False, policy_overrides=TINY)
    train(demo_file, "dp", tmp_path / "r", steps=10, train_overrides=FAST, **kw)
    tr = train(demo_file, "dp", tmp_path / "r", steps=15, resume=True,
               train_overrides={**FAST, "checkpoint_every": 5, "log_every": 1}, **kw)
    assert tr.step == 15 and tr.tcfg.checkpoint_every == 5 and tr.tcfg.log_every == 1
    with pytest.raises(ConfigError, match=r"lr = 0\.001 \(asked 0\.01\), seed = 0 \(asked 3\) cannot change"):
        train(demo_file, "dp", tmp_path / "r", steps=20, resume=True,
              train_overrides={**FAST, "lr": 0.01, "seed": 3}, **kw)
    with pytest.raises(ConfigError, match="augment = 'none' \\(asked 'rot180'\\)"):
        train(demo_file, "dp", tmp_path / "r", steps=20, resume=True, train_overrides={"augment": "rot180"}, **kw)
    assert load_checkpoint(tmp_path / "r" / "last.pt")["step"] == 15  # the refused runs wrote nothing


def test_resume_refuses_a_different_dataset(trained, tmp_path):
    other = write_demos(tmp_path / "other.hdf5", seed=1)
    with pytest.raises(ConfigError, match="different dataset"):
        train(other, "ours", trained, steps=30, batch_size=16, resume=True, progress=False)
    with pytest.raises(ConfigError, match="--resume"):
        train(other, "ours", trained, steps=30, batch_size=16, progress=False)


def test_fingerprint_tracks_the_arrays(demo_file, tmp_path):
    a = load_demonstrations(demo_file).fingerprint
    assert load_demonstrations(write_demos(tmp_path / "same.hdf5")).fingerprint == a
    with h5py.File(write_demos(tmp_path / "edit.hdf5"), "a") as f:
        f["data/demo_1/actions"][3, 0] += 1.0
    assert load_demonstrations(tmp_path / "edit.hdf5").fingerprint != a


def test_bad_demo_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_demonstrations(tmp_path / "missing.hdf5")
    with h5py.File(tmp_path / "bad.hdf5", "w") as f:
        f["data/demo_0/actions"] = np.zeros((5, 2))
    with pytest.raises(ConfigError, match="obs/keypoints"):
        load_demonstrations(tmp_path / "bad.hdf5")


def test_tiny_overfit_loss_drops(demo_file):
    """One short episode: in 300 steps the diffusion MSE (dp) falls below 1/4 of its start;
    in 100 steps the inverse-dynamics loss (ours) falls below 1/10."""
    d = load_demonstrations(write_demos(Path(demo_file).with_name("one.hdf5"), episodes=1, T=20))
    diff = DiffusionConfig(timestep_sampler="uniform", learn_sigma=False)

    def run(variant: str, steps: int) -> tuple[dict, dict]:
        pcfg = PolicyConfig(variant=variant, unet=UNetConfig(down_dims=(16, 32), step_embed_dim=16, n_groups=4),
                            inverse=InverseDynamicsConfig(hidden_dims=(64,)), diffusion=diff)
        tcfg = TrainConfig(steps=steps, batch_size=16, lr=3e-3, warmup_steps=10, checkpoint_every=10**9)
        tr = Trainer(d, pcfg, tcfg, Path(demo_file).parent / "overfit")
        logs = [tr.train_step() for _ in range(steps)]
        keys = logs[0].keys()
        return ({k: np.mean([m[k] for m in logs[:20]]) for k in keys}, {k: np.mean([m[k] for m in logs[-20:]]) for k in keys})

    first, last = run("dp", 300)
    assert last["mse"] < first["mse"] / 4, (first, last)
    first, last = run("ours", 100)
    assert last["inv"] < first["inv"] / 10, (first, last)


def test_augmented_run_records_its_setting(demo_file, tmp_path):
    tr = train(demo_file, "dp", tmp_path, steps=3, batch_size=8, policy_overrides=TINY,
               train_overrides={**FAST, "augment": "rot180"}, evaluator=None, progress=False)
    ck = load_checkpoint(tmp_path / "last.pt")
    assert ck["train_config"]["augment"] == "rot180" and tr.windows.augment == "rot180"
    # the state normaliser was fitted on the demonstrations and their turned windows
    lo = tr.state_norm.offset - 1.0 / tr.state_norm.scale
    turned_min = float(turn_about_goal_centre(load_demonstrations(demo_file).states).min())
    assert float(lo.min()) <= turned_min + 1e-3
