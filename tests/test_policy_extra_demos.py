"""`s2r policy train --extra-demos`: another demonstrations file's windows drawn as extra
windows (their share set by --extra-fraction), exactly the windows the sampler draws from it,
recorded in the checkpoint."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from policy.diffusion.checkpoint import load_checkpoint
from policy.diffusion.collected import windows_from_demonstrations
from policy.diffusion.dataset import load_demonstrations
from policy.diffusion.trainer import train
from s2r.core.errors import ConfigError

from test_policy_train import FAST, TINY, write_demos  # noqa: E402  (tests folder is on sys.path under pytest)

torch.set_num_threads(1)
SHORT = {**TINY, "T_p": 8}


def _with_plan_starts(path: Path, every: int = 4) -> Path:
    """Mark every ``every``-th step of each episode as a plan start (as the state expert writes)."""
    with h5py.File(path, "a") as f:
        for name in f["data"]:
            T = len(f["data"][name]["actions"])
            f["data"][name]["plan_start"] = (np.arange(T) % every == 0).astype(np.uint8)
    return path


def test_windows_are_the_episodes_steps_padded_at_both_ends(tmp_path):
    path = write_demos(tmp_path / "d.hdf5", episodes=2, T=12)
    d = load_demonstrations(path)
    w = windows_from_demonstrations(path, T_p=8, T_s=2, T_a=4, windows="all")
    # starts -1 .. 12 - 8 + 4 - 1 = 7 in each episode of 12 steps: 9 windows each
    assert len(w) == 18 and w.episode.tolist() == [0] * 9 + [1] * 9
    assert w.step.tolist() == list(range(9)) * 2  # the labelled step t = start + T_s - 1
    for i, (e, t) in enumerate(zip(w.episode, w.step)):
        lo, hi = (0, 11) if e == 0 else (12, 23)
        steps = lo + t - 1 + np.arange(8)
        assert np.array_equal(w.states[i], d.states[np.clip(steps, lo, hi)].astype(np.float32))
        assert np.array_equal(w.actions[i], d.actions[np.clip(steps, lo, hi)].astype(np.float32))
        assert w.valid[i].tolist() == ((steps >= lo) & (steps <= hi)).tolist()
    assert w.expert.all() and w.summary()["kind"] == "demonstrations" and w.summary()["episodes"] == 2


def test_plan_start_windows_keep_only_the_labelled_plan_starts(tmp_path):
    path = _with_plan_starts(write_demos(tmp_path / "d.hdf5", episodes=2, T=12))
    w = windows_from_demonstrations(path, T_p=8, T_s=2, T_a=4)
    assert w.step.tolist() == [0, 4, 8] * 2
    with pytest.raises(ConfigError, match="no plan_start"):
        windows_from_demonstrations(write_demos(tmp_path / "n.hdf5", episodes=1, T=12), 8, 2, 4)


def test_training_draws_the_extra_demos_at_their_share_and_records_them(tmp_path):
    demos = write_demos(tmp_path / "d.hdf5", episodes=2, T=25)
    other = write_demos(tmp_path / "o.hdf5", episodes=1, T=25, seed=7)
    kw = dict(batch_size=16, policy_overrides=SHORT, evaluator=None, progress=False)
    tr = train(demos, "ours", tmp_path / "run", steps=20, extra_demos=[other],
               train_overrides={**FAST, "extra_fraction": 0.5}, **kw)
    ds = load_checkpoint(tmp_path / "run" / "last.pt")["dataset"]
    w = windows_from_demonstrations(other, T_p=8, T_s=tr.pcfg.T_s, T_a=tr.pcfg.T_a, windows="all")
    assert ds["extra"][0]["kind"] == "demonstrations" and ds["extra"][0]["fingerprint"] == w.fingerprint
    assert ds["windows"]["extra"] == [len(w)] == [22]  # starts -1 .. 25 - 8 + 4 - 1 = 20
    assert sum(ds["sampled"]) == 20 * 16 and 0.3 < ds["sampled"][1] / (20 * 16) < 0.7  # half of each batch
    # a resume needs the same extra demonstrations
    with pytest.raises(ConfigError, match=r"trained with 1 extra file\(s\) \(--extra-data, then --extra-demos\), given 0"):
        train(demos, "ours", tmp_path / "run", steps=22, resume=True, train_overrides=FAST, **kw)


@pytest.mark.parametrize("frame", ["world", "block"])
def test_outside_normalizer_is_measured_in_the_frame_the_model_sees(tmp_path, frame):
    # the same file as --data and --extra-demos: the normaliser is fitted on every window as
    # the model sees it (in the block frame with frame = block), so none of them lies outside
    demos = write_demos(tmp_path / "d.hdf5", episodes=2, T=25)
    train(demos, "ours", tmp_path / "run", steps=2, batch_size=8, extra_demos=[demos],
          policy_overrides={**SHORT, "frame": frame}, train_overrides=FAST, evaluator=None, progress=False)
    extra = load_checkpoint(tmp_path / "run" / "last.pt")["dataset"]["extra"][0]
    assert extra["outside_normalizer"] == 0.0 and extra["windows"] == 2 * 22
