"""The one-step denoising diagnosis: shapes, the noise it adds, and its refusals."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from policy.diffusion.runtime import load_policy_from_checkpoint
from policy.pushl.demos import read_demos

from test_policy_train import TINY, tiny_checkpoint  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.append(str(ROOT / "benchmarks"))
import policy_denoise  # noqa: E402

torch.set_num_threads(1)
DEMOS = ROOT / "fixtures/demos/pushl_expert_plan_starts_1223_15.hdf5"


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("denoise"), TINY)


def test_noise_grows_with_t_and_every_error_is_reported(ckpt):
    pol = load_policy_from_checkpoint(ckpt)
    demos = read_demos(DEMOS)[0][:3]
    res = policy_denoise.denoise_errors(pol, demos, 0.9, [1, 50, 99])
    assert res["windows"] == 3 and [r["t"] for r in res["by_t"]] == [1, 50, 99]
    noise = [r["input_noise_pusher"][0] for r in res["by_t"]]
    assert noise[0] < noise[1] < noise[2]  # the cosine schedule's noise, in sim units
    for r in res["by_t"]:
        assert len(r["pusher_error"]) == len(r["action_error"]) == policy_denoise.N
        assert all(e >= 0 for e in r["pusher_error"] + r["action_error"])
    assert len(res["inverse_on_true_states"]) == policy_denoise.N


def test_readout_noise_row_is_the_floor_at_zero_and_reaches_the_read_out(ckpt):
    pol = load_policy_from_checkpoint(ckpt)
    demos = read_demos(DEMOS)[0][:3]
    res = policy_denoise.denoise_errors(pol, demos, 0.9, [50], readout_noise=(0.0, 1000.0))
    zero, big = res["readout_noise"]
    assert zero["sigma"] == 0.0 and np.allclose(zero["action_error"], res["inverse_on_true_states"])
    # (the tiny network is untrained, so only that the noise reaches its read-out is testable)
    assert np.abs(np.subtract(big["action_error"], zero["action_error"])).max() > 1.0
    # the noise has its own random stream: the per-t rows are the ones measured without it
    assert res["by_t"] == policy_denoise.denoise_errors(pol, demos, 0.9, [50])["by_t"]


def test_refusals_are_one_line(ckpt, capsys):
    assert policy_denoise.main(["--checkpoint", str(ckpt), "--demos", str(DEMOS), "--t", "100"]) == 2
    assert "--t 100: the checkpoint's diffusion has steps 0..99" in capsys.readouterr().err
    assert policy_denoise.main(["--checkpoint", str(ROOT / "nope.pt")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert policy_denoise.main(["--checkpoint", str(ckpt), "--demos", str(ROOT / "README.md")]) == 2
    assert "not an HDF5 file" in capsys.readouterr().err
    assert policy_denoise.main(["--checkpoint", str(ckpt), "--readout-noise", "-1"]) == 2
    assert "--readout-noise -1: sigmas must be >= 0" in capsys.readouterr().err


def test_a_block_frame_checkpoint_is_refused_by_the_world_frame_diagnosis(tmp_path, capsys):
    ck = tiny_checkpoint(tmp_path, {**TINY, "frame": "block"})
    assert policy_denoise.main(["--checkpoint", str(ck), "--demos", str(DEMOS)]) == 2
    assert "frame = 'block'; this script noises the world-frame windows" in capsys.readouterr().err


def test_relative_states_are_measured_in_absolute_sim_units(tmp_path):
    """A relative-states checkpoint is noised and read out in its own diffused units but
    reported in sim units: the inverse model on the true future is the same number as a
    plain checkpoint of the same weights gives, and the input noise is much finer."""
    rel = load_policy_from_checkpoint(tiny_checkpoint(tmp_path, {**TINY, "relative_states": True}))
    demos = read_demos(DEMOS)[0][:3]
    res = policy_denoise.denoise_errors(rel, demos, 0.9, [50])
    gain = rel.model.relative_gain
    rel.model.cfg.relative_states = False  # the same weights read as absolute states
    plain = policy_denoise.denoise_errors(rel, demos, 0.9, [50])
    assert res["inverse_on_true_states"] == pytest.approx(plain["inverse_on_true_states"], abs=1e-3)
    # the next pusher position is noised in units 1 / gain[T_s] finer than the absolute ones
    ratio = plain["by_t"][0]["input_noise_pusher"][0] / res["by_t"][0]["input_noise_pusher"][0]
    assert ratio > 0.5 * float(gain[rel.model.cfg.T_s, 28:30].min())
