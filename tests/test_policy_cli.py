"""``s2r policy train / eval / export`` end to end on a toy demonstration file."""

from __future__ import annotations

import json

import pytest

from s2r.cli import main

from test_policy_train import write_demos  # noqa: E402  (tests folder is on sys.path under pytest)


def test_train_eval_export_cli(tmp_path, capsys):
    data = write_demos(tmp_path / "demos.hdf5", episodes=2, T=25)
    out = tmp_path / "run"
    args = ["policy", "train", "--data", str(data), "--variant", "ours", "--out", str(out), "--steps", "4",
            "--batch", "8", "--down-dims", "8,16", "--eval-every", "0"]
    assert main(args) == 0
    assert (out / "last.pt").is_file() and (out / "train_log.jsonl").is_file()
    assert main(args) == 2  # exists: refuses without --resume
    assert main(args[:-4] + ["--steps", "6", "--resume"]) == 0
    capsys.readouterr()
    assert main(["policy", "eval", "--checkpoint", str(out / "last.pt"), "--seeds", "100000-100049", "--episodes", "1",
                 "--max-steps", "6", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["episodes"] == 1 and res["per_episode"][0]["seed"] == 100000 and res["mean_steps"] == 6
    for key in ("success_rate", "mean_score", "inference_ms_median"):
        assert key in res
    assert res["plan_calls"] == 2 and res["action_steps"] == 4  # 6 steps, a plan every T_a = 4
    assert main(["policy", "eval", "--checkpoint", str(out / "last.pt"), "--episodes", "1", "--max-steps", "6",
                 "--action-steps", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["plan_calls"] == 2 and res["action_steps"] == 3
    assert main(["policy", "eval", "--checkpoint", str(out / "last.pt"), "--episodes", "1", "--action-steps", "15"]) == 2
    assert "action steps 15: T_p = 16 too short" in capsys.readouterr().err
    assert main(["policy", "export", "--checkpoint", str(out / "last.pt"), "--out", str(tmp_path / "slim.pt")]) == 0
    assert (tmp_path / "slim.pt").stat().st_size < (out / "last.pt").stat().st_size


def test_eval_missing_checkpoint_is_a_clear_error(tmp_path, capsys):
    assert main(["policy", "eval", "--checkpoint", str(tmp_path / "nope.pt")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_eval_non_checkpoint_file_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "notes.pt"
    bad.write_text("not a checkpoint\n")
    assert main(["policy", "eval", "--checkpoint", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"policy checkpoint {bad}: cannot be read as a torch checkpoint" in err
    assert len(err.strip().splitlines()) == 1  # one line, no torch traceback text


def _toy_run(tmp_path, *flags: str):
    """A 3-step ``ours`` run with ``flags`` on 2 toy demonstrations -> (data, out, args, last.pt)."""
    import torch

    data = write_demos(tmp_path / "demos.hdf5", episodes=2, T=25)
    out = tmp_path / "run"
    args = ["policy", "train", "--data", str(data), "--variant", "ours", "--out", str(out), "--steps", "3",
            "--batch", "8", "--down-dims", "8,16", "--eval-every", "0", *flags]
    assert main(args) == 0
    return data, out, args, torch.load(out / "last.pt", weights_only=False)


def _plan_calls(out, capsys) -> int:
    """``policy eval`` of OUT/last.pt for 5 steps of one episode -> its planning calls."""
    capsys.readouterr()
    assert main(["policy", "eval", "--checkpoint", str(out / "last.pt"), "--episodes", "1", "--max-steps", "5",
                 "--json"]) == 0
    return json.loads(capsys.readouterr().out)["plan_calls"]


def test_horizon_sets_the_prediction_length_of_a_new_run_only(tmp_path, capsys):
    data, out, args, ck = _toy_run(tmp_path, "--horizon", "8")
    assert ck["policy_config"]["T_p"] == 8
    assert _plan_calls(out, capsys) == 2
    # the network's length cannot change on a resume
    assert main(args[:-2] + ["--horizon", "16", "--resume"]) == 2
    assert "T_p cannot change" in capsys.readouterr().err
    # too short for T_s = 2, T_a = 4 and the inverse model's 2 future states; not a multiple of the levels
    six = [str(tmp_path / "r6") if x == str(out) else x for x in args[:-1]] + ["6"]
    assert main(six) == 2
    assert "T_p = 6 too short" in capsys.readouterr().err
    assert main(["policy", "train", "--data", str(data), "--variant", "dp", "--out", str(tmp_path / "r2"),
                 "--down-dims", "8,16", "--horizon", "9"]) == 2
    assert "T_p = 9 must be divisible by 2^1" in capsys.readouterr().err


def test_cond_encoder_encodes_the_observation_of_a_new_run_only(tmp_path, capsys):
    _, out, args, ck = _toy_run(tmp_path, "--cond-encoder", "32,24")
    assert tuple(ck["policy_config"]["unet"]["cond_encoder_dims"]) == (32, 24)
    assert tuple(ck["policy_config"]["unet"]["down_dims"]) == (8, 16)  # --down-dims and --cond-encoder combine
    # 60 = T_s * 30 observation entries -> 32 -> 24 (the last layer linear)
    assert tuple(ck["model"]["unet.cond_encoder.0.weight"].shape) == (32, 60)
    assert tuple(ck["model"]["unet.cond_encoder.2.weight"].shape) == (24, 32)
    assert _plan_calls(out, capsys) == 2
    assert main(args[:-1] + ["16", "--resume"]) == 2
    assert "unet.cond_encoder_dims cannot change" in capsys.readouterr().err


def test_pusher_relative_cond_is_recorded_and_fixed_for_the_run(tmp_path, capsys):
    _, out, args, ck = _toy_run(tmp_path, "--pusher-relative-cond")
    assert ck["policy_config"]["pusher_relative_cond"] is True
    # the FiLM maps read T_s * (30 + 28) = 116 condition entries beside the 64 of the step embedding
    film = [v for k, v in ck["model"].items() if k.endswith("film.1.weight")]
    assert len(film) == 8 and all(w.shape[1] == 64 + 116 for w in film)  # 4 down, 2 mid, 2 up
    assert _plan_calls(out, capsys) == 2
    (tmp_path / "plain").mkdir()
    _, _, args0, ck0 = _toy_run(tmp_path / "plain")
    assert ck0["policy_config"]["pusher_relative_cond"] is False
    capsys.readouterr()
    assert main(args0 + ["--pusher-relative-cond", "--resume"]) == 2
    assert "pusher_relative_cond cannot change" in capsys.readouterr().err


def test_the_block_frame_is_recorded_and_fixed_for_the_run_and_trains_in_that_frame(tmp_path, capsys):
    import numpy as np
    import torch

    from policy.diffusion.config import TrainConfig, policy_config_from_dict
    from policy.diffusion.dataset import load_demonstrations
    from policy.diffusion.normalizer import Normalizer
    from policy.diffusion.trainer import Trainer

    data, out, args, ck = _toy_run(tmp_path, "--frame", "block")
    assert ck["policy_config"]["frame"] == "block"
    # the FiLM maps read T_s * 30 + 5 (the frame's pose and block) entries beside the step embedding's 64
    film = [v for k, v in ck["model"].items() if k.endswith("film.1.weight")]
    assert len(film) == 8 and all(w.shape[1] == 64 + 65 for w in film)
    assert _plan_calls(out, capsys) == 2
    assert main(args + ["--resume", "--frame", "world"]) == 2
    assert "frame cannot change" in capsys.readouterr().err
    # the trainer's normalisers are fitted on the windows as seen from each one's frame
    tr = Trainer(load_demonstrations(data), policy_config_from_dict(ck["policy_config"]),
                 TrainConfig(steps=1, batch_size=8), tmp_path / "t")
    S, A = tr.windows.get(torch.arange(len(tr.windows)))[:2]
    Sf, Af, _ = tr._in_frame(S, A)
    fit_f, fit_w = Normalizer.fit(Sf.reshape(-1, 30).numpy()), Normalizer.fit(S.reshape(-1, 30).numpy())
    assert np.allclose(tr.state_norm.offset, fit_f.offset) and not np.allclose(tr.state_norm.offset, fit_w.offset)
    assert np.allclose(tr.action_norm.scale, Normalizer.fit(Af.reshape(-1, 2).numpy()).scale)
    # with relative states the gain is fitted on the windows in their frame too
    (tmp_path / "rel").mkdir()
    _, out_rel, _, ck_rel = _toy_run(tmp_path / "rel", "--frame", "block", "--relative-states")
    cur = Sf[:, ck_rel["policy_config"]["T_s"] - 1 : ck_rel["policy_config"]["T_s"]]
    span = (tr.state_norm.normalize(Sf) - tr.state_norm.normalize(cur)).abs().amax(0).clamp_min(1e-3)
    assert torch.allclose(ck_rel["model"]["relative_gain"], 1.0 / span, rtol=1e-4)


def test_the_goal_condition_is_recorded_and_fixed_for_the_run(tmp_path, capsys):
    _, out, args, ck = _toy_run(tmp_path, "--frame", "block", "--goal-condition")
    assert ck["policy_config"]["goal_condition"] is True
    # T_s * 30 + 5 (the frame) + 28 (each keypoint's goal error) condition entries beside the step embedding's 64
    film = [v for k, v in ck["model"].items() if k.endswith("film.1.weight")]
    assert len(film) == 8 and all(w.shape[1] == 64 + 93 for w in film)
    assert _plan_calls(out, capsys) == 2
    (tmp_path / "plain").mkdir()
    _, _, args0, ck0 = _toy_run(tmp_path / "plain", "--frame", "block")
    assert ck0["policy_config"]["goal_condition"] is False
    capsys.readouterr()
    assert main(args0 + ["--goal-condition", "--resume"]) == 2
    assert "goal_condition cannot change" in capsys.readouterr().err


def test_relative_states_and_prediction_type_are_recorded_and_fixed_for_the_run(tmp_path, capsys):
    import torch

    data, out, args, ck = _toy_run(tmp_path, "--relative-states", "--prediction-type", "sample")
    assert ck["policy_config"]["relative_states"] is True
    assert ck["policy_config"]["diffusion"]["prediction_type"] == "sample"
    gain = ck["model"]["relative_gain"]
    assert gain.shape == (16, 30) and torch.equal(gain, ck["ema"]["model"]["relative_gain"])
    assert not torch.allclose(gain, torch.ones(16, 30))  # fitted on the windows, in the raw and the EMA weights
    assert _plan_calls(out, capsys) == 2
    assert main(args[:-2] + ["--prediction-type", "v", "--resume"]) == 2
    assert "diffusion.prediction_type cannot change" in capsys.readouterr().err
    assert main(["policy", "train", "--data", str(data), "--variant", "dp", "--out", str(tmp_path / "dp"),
                 "--relative-states"]) == 2
    assert "relative_states applies to the state variants" in capsys.readouterr().err


def test_inference_steps_sampler_trains_on_the_default_sampler_timesteps(tmp_path, capsys):
    _, out, args, ck = _toy_run(tmp_path, "--timestep-sampler", "inference-steps", "--inference-steps", "4")
    assert ck["policy_config"]["diffusion"]["timestep_sampler"] == "inference-steps"
    assert ck["timestep_sampler"] == {}  # no loss history to keep
    assert _plan_calls(out, capsys) == 2
    assert main(args[:-4] + ["--timestep-sampler", "uniform", "--resume"]) == 2
    assert "diffusion.timestep_sampler cannot change" in capsys.readouterr().err


def test_inverse_history_widens_the_inverse_model_of_a_new_run_only(tmp_path, capsys):
    data, out, args, ck = _toy_run(tmp_path, "--inverse-history", "2")
    assert ck["policy_config"]["inverse"]["T_h"] == 2
    # (T_h + T_f) * 30 = (2 + 2) * 30 inputs to the first layer
    first = [v for k, v in ck["model"].items() if k.startswith("inverse.") and k.endswith("0.weight")]
    assert [tuple(w.shape) for w in first] == [(256, 120)]
    assert _plan_calls(out, capsys) == 2
    assert main(args[:-2] + ["--inverse-history", "1", "--resume"]) == 2
    assert "inverse.T_h cannot change" in capsys.readouterr().err
    assert main(["policy", "train", "--data", str(data), "--variant", "ours", "--out", str(tmp_path / "r3"),
                 "--inverse-history", "3"]) == 2
    assert "T_h = 3 must not exceed T_s = 2" in capsys.readouterr().err


def test_export_writes_the_given_sampling_into_the_config(tmp_path, capsys):
    """``s2r policy export --candidates 8 --temperature 1``: the slim file samples that way
    with no flags (its policy config says so); without the flags the config is copied as it is."""
    import torch

    from policy.diffusion.runtime import sampled_config

    data, out, args, ck = _toy_run(tmp_path)
    assert ck["policy_config"]["diffusion"]["num_candidates"] == 1
    slim = tmp_path / "slim.pt"
    assert main(["policy", "export", "--checkpoint", str(out / "last.pt"), "--out", str(slim),
                 "--candidates", "8", "--temperature", "1"]) == 0
    assert "sampling temperature=1.0, candidates=8)" in capsys.readouterr().err
    got = torch.load(slim, weights_only=False)
    cfg = sampled_config(got)
    assert cfg.diffusion.num_candidates == 8 and cfg.diffusion.init_noise_temperature == 1.0
    assert got["exported_sampling"] == {"temperature": 1.0, "candidates": 8}
    plain = tmp_path / "plain.pt"
    assert main(["policy", "export", "--checkpoint", str(out / "last.pt"), "--out", str(plain)]) == 0
    again = torch.load(plain, weights_only=False)
    assert again["policy_config"] == ck["policy_config"] and "exported_sampling" not in again

