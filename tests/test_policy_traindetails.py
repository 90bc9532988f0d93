"""Issue #15 steps 3-4: the authors' training details as configuration (input perturbation,
a non-negative t = 0 term, the EMA power warm-up, AdamW betas, eval-time samplers) and
checkpoint selection by closed-loop rollouts (`s2r policy select`)."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from policy.diffusion import selection
from policy.diffusion.checkpoint import export_checkpoint, load_checkpoint, save_checkpoint
from policy.diffusion.config import (
    DiffusionConfig,
    InverseDynamicsConfig,
    PolicyConfig,
    TrainConfig,
    UNetConfig,
    policy_config_from_dict,
    to_dict,
    train_config_from_dict,
    with_sampling,
)
from policy.diffusion.ema import EMA, ema_decay
from policy.diffusion.gaussian_diffusion import GaussianDiffusion, discretized_gaussian_nll, gaussian_nll
from policy.diffusion.runtime import load_policy_from_checkpoint
from policy.diffusion.schedule import extract
from policy.diffusion.trainer import Trainer, train
from s2r.cli import main
from s2r.core.errors import ConfigError, S2RError

from test_policy_train import write_demos  # noqa: E402  (tests folder is on sys.path under pytest)

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parent.parent
TINY = {
    "unet": UNetConfig(down_dims=(8, 16), step_embed_dim=16, n_groups=4),
    "inverse": InverseDynamicsConfig(hidden_dims=(32,)),
}
FAST = {"log_every": 2, "checkpoint_every": 100, "snapshot_every": 2, "warmup_steps": 2, "eval_every": 0}


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> Path:
    return write_demos(tmp_path_factory.mktemp("demos") / "demos.hdf5", episodes=2, T=25)


@pytest.fixture(scope="module")
def run_dir(demo_file, tmp_path_factory) -> Path:
    """A tiny run with EMA snapshots at steps 2, 4, 6 and last.pt at step 6."""
    out = tmp_path_factory.mktemp("run")
    train(demo_file, "ours", out, steps=6, batch_size=8, policy_overrides=TINY, train_overrides=FAST, progress=False)
    return out


# ---- input perturbation -------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["epsilon", "v", "sample"])
def test_input_perturbation_changes_x_t_but_not_the_target(kind):
    g = torch.Generator().manual_seed(3)
    x0 = torch.rand(4, 8, 3, generator=g) * 2 - 1
    noise, xi = torch.randn(x0.shape, generator=g), torch.randn(x0.shape, generator=g)
    t = torch.tensor([0, 5, 20, 49])
    seen = []

    def fn(x, tt):
        seen.append(x.clone())
        return torch.zeros_like(x)  # output 0: mse = mean(target^2), the target alone

    plain = GaussianDiffusion(DiffusionConfig(num_train_timesteps=50, prediction_type=kind, learn_sigma=False))
    pert = GaussianDiffusion(dataclasses.replace(plain.cfg, input_perturbation=0.1))
    a = plain.training_losses(fn, x0, t, noise)
    b = pert.training_losses(fn, x0, t, noise, perturbation=xi)
    s = plain.schedule
    expect = extract(s.sqrt_ac, t, 3) * x0 + extract(s.sqrt_one_minus_ac, t, 3) * (noise + 0.1 * xi)
    assert torch.equal(seen[1], expect)
    assert not torch.allclose(seen[0], seen[1])
    assert torch.equal(a["mse"], b["mse"])  # the target is the clean one
    if kind == "v":  # v of the clean eps: sqrt(ab) eps - sqrt(1 - ab) x0
        v = extract(s.sqrt_ac, t, 3) * noise - extract(s.sqrt_one_minus_ac, t, 3) * x0
        assert torch.allclose(b["mse"], (v**2).flatten(1).mean(1))
    # the perturbation is ignored when off, and required when on
    assert torch.equal(plain.training_losses(fn, x0, t, noise, perturbation=xi)["mse"], a["mse"])
    with pytest.raises(ValueError, match="needs the perturbation"):
        pert.training_losses(fn, x0, t, noise)


def test_trainer_draws_xi_from_its_generator_only_when_on(demo_file, tmp_path):
    from policy.diffusion.dataset import load_demonstrations

    demos = load_demonstrations(demo_file)
    pc = PolicyConfig(variant="ours", **TINY)
    runs = {}
    for gamma in (0.0, 0.0, 0.1):
        tr = Trainer(demos, dataclasses.replace(pc, diffusion=DiffusionConfig(input_perturbation=gamma)),
                     TrainConfig(batch_size=4, seed=1), tmp_path / str(len(runs)))
        loss = tr.train_step()["loss"]
        runs[len(runs)] = (loss, tr.gen.get_state())
    assert runs[0][0] == runs[1][0] and torch.equal(runs[0][1], runs[1][1])  # off: reproducible stream
    assert runs[2][0] != runs[0][0] and not torch.equal(runs[2][1], runs[0][1])  # on: xi drawn from it


# ---- t = 0 term -------------------------------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(
    x=st.floats(-1.0, 1.0),
    mean=st.floats(-3.0, 3.0),
    logvar=st.floats(-25.0, 4.0),
    width=st.sampled_from([2.0 / 255.0, 1e-3, 0.05, 0.5, 2.0]),
)
def test_discretized_t0_nll_is_never_negative(x, mean, logvar, width):
    nll = discretized_gaussian_nll(torch.tensor([x]), torch.tensor([mean]), torch.tensor([logvar]), width)
    assert torch.isfinite(nll).all() and float(nll) >= 0.0


def test_discretized_t0_nll_matches_the_bin_probability():
    x = torch.tensor([-1.0, -0.3, 0.0, 0.4, 1.0])
    mean, logvar, w = torch.full_like(x, 0.1), torch.full_like(x, math.log(0.05**2)), 2.0 / 255.0
    nll = discretized_gaussian_nll(x, mean, logvar, w).double()
    Phi = lambda z: 0.5 * math.erfc(-z / math.sqrt(2))  # noqa: E731  (accurate in the left tail)
    for i, xi in enumerate(x.tolist()):
        lo = -math.inf if xi - w / 2 <= -1 else (xi - w / 2 - 0.1) / 0.05
        hi = math.inf if xi + w / 2 >= 1 else (xi + w / 2 - 0.1) / 0.05
        p = Phi(-lo) - Phi(-hi) if lo > 0 else Phi(hi) - Phi(lo)  # P(lo < Z < hi), on the tail's side
        assert float(nll[i]) == pytest.approx(-math.log(max(p, 1e-12)), rel=2e-3, abs=1e-5)
    # sigma >> bin: the continuous NLL + log(1 / w) (nats)
    assert float(nll[2]) == pytest.approx(float(gaussian_nll(x[2:3], mean[2:3], logvar[2:3])) - math.log(w), rel=1e-3)
    assert float(gaussian_nll(x[2:3], mean[2:3], logvar[2:3])) < 0  # what the continuous term does


def test_t0_term_switch_in_the_loss():
    net = lambda x, tt: torch.cat([0.3 * x, torch.zeros_like(x)], dim=-1)  # noqa: E731
    g = torch.Generator().manual_seed(0)
    x0 = torch.rand(6, 8, 3, generator=g) * 2 - 1
    noise = torch.randn(x0.shape, generator=g)
    t = torch.zeros(6, dtype=torch.long)
    gauss = GaussianDiffusion(DiffusionConfig(num_train_timesteps=100)).training_losses(net, x0, t, noise)
    disc = GaussianDiffusion(DiffusionConfig(num_train_timesteps=100, t0_term="discretized")).training_losses(
        net, x0, t, noise)
    assert (gauss["vb"] < 0).all() and (disc["vb"] >= 0).all()
    assert torch.equal(gauss["mse"], disc["mse"])
    t = torch.full((6,), 7, dtype=torch.long)  # t > 0: the KL terms are the same
    a = GaussianDiffusion(DiffusionConfig(num_train_timesteps=100)).training_losses(net, x0, t, noise)
    b = GaussianDiffusion(DiffusionConfig(num_train_timesteps=100, t0_term="discretized")).training_losses(
        net, x0, t, noise)
    assert torch.equal(a["vb"], b["vb"])


def _loss_aware_p(loss: np.ndarray) -> np.ndarray:
    """The loss-aware sampler's law for per-t loss samples (T, n), its own code."""
    from policy.diffusion.timestep_sampler import LossAwareSampler

    T, n = loss.shape
    s = LossAwareSampler(T, history=n)
    for j in range(n):
        s.update(torch.arange(T), torch.as_tensor(loss[:, j]))
    assert s.warmed_up
    return s.weights()


def test_discretized_t0_term_stops_over_drawing_t0_on_the_shipped_checkpoint():
    """Per-t losses of the checkpoint shipped until session 18 (ours_legacy.pt) on its demos:
    with the continuous t = 0 term the
    hybrid loss at t = 0 is negative (vb_0 ~ -5 bits) and the loss-aware sampler draws
    t = 0 ~12x more than uniform; the discretised term is >= 0 and draws it less."""
    from policy.diffusion.dataset import WindowSampler, load_demonstrations
    from policy.diffusion.runtime import model_from_checkpoint

    model, sn, an = model_from_checkpoint(load_checkpoint(ROOT / "fixtures" / "policy" / "ours_legacy.pt"))
    cfg = model.cfg
    w = WindowSampler(load_demonstrations(ROOT / "fixtures" / "demos" / "pushl_expert_200.hdf5"), cfg.T_p, cfg.T_s, cfg.T_a)
    S, A, V = w.sample(32, torch.Generator().manual_seed(0))
    Sn, An = sn.normalize(S), an.normalize(A)
    T = model.diffusion.num_timesteps
    p0, vb0 = {}, {}
    for term in ("gaussian", "discretized"):
        model.diffusion.cfg = dataclasses.replace(cfg.diffusion, t0_term=term)
        g = torch.Generator().manual_seed(1)
        losses = []
        with torch.no_grad():
            for t in range(T):
                noise = torch.randn(Sn.shape, generator=g)
                terms = model.compute_losses(Sn, An, torch.full((32,), t, dtype=torch.long), noise, V)
                losses.append(terms["loss"].numpy())
                if t == 0:
                    vb0[term] = float(terms["vb"].mean())
        p0[term] = float(_loss_aware_p(np.stack(losses))[0])
    assert vb0["gaussian"] < -3.0 and vb0["discretized"] >= 0.0
    assert p0["gaussian"] > 0.1  # ~0.12 measured (12x uniform)
    assert p0["discretized"] < 0.8 * p0["gaussian"]  # ~0.09 measured


# ---- EMA ------------------------------------------------------------------------------------
def test_ema_decay_values():
    assert ema_decay(0, 0.9999, 0.75) == 0.0
    assert ema_decay(1, 0.9999, 0.75) == pytest.approx(1 - 2**-0.75, abs=1e-15)  # 0.40539644...
    assert ema_decay(1, 0.9999, 0.75) == pytest.approx(0.405396442, abs=1e-9)
    assert ema_decay(9, 0.9999, 0.75) == pytest.approx(0.822172059, abs=1e-9)
    assert ema_decay(99, 0.9999, 0.75) == pytest.approx(1 - 100**-0.75, abs=1e-15)  # 0.96837722
    assert ema_decay(10**6, 0.9999, 0.75) == 0.9999  # capped
    assert ema_decay(0, 0.999) == 0.1 and ema_decay(10, 0.999) == 0.55 and ema_decay(10**5, 0.999) == 0.999
    for bad in ((-1, 0.9, 0.0), (0, 1.0, 0.0), (0, 0.9, -0.5), (0, float("nan"), 0.0)):
        with pytest.raises(ValueError):
            ema_decay(*bad)


def test_ema_power_first_update_copies_and_state_round_trips():
    net = torch.nn.Linear(3, 2)
    ema = EMA(net, 0.9999, 0.75)
    with torch.no_grad():
        net.weight.add_(1.0)
    ema.update(net)
    assert torch.equal(ema.model.weight, net.weight)  # decay 0 at the first update
    sd = ema.state_dict()
    assert sd["power"] == 0.75
    old = {k: v for k, v in sd.items() if k != "power"}  # a state written before the field
    e2 = EMA(net, 0.999)
    e2.load_state_dict(old)
    assert e2.power == 0.0 and e2.num_updates == 1


# ---- optimiser / configs / old checkpoints --------------------------------------------------
def test_betas_and_ema_settings_reach_the_trainer(demo_file, tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["policy", "train", "--data", str(demo_file), "--variant", "dp", "--out", str(out), "--steps", "2",
                 "--batch", "4", "--down-dims", "8,16", "--eval-every", "0", "--adam-betas", "0.95,0.999",
                 "--ema-power", "0.75", "--ema-max-decay", "0.9999", "--input-perturbation", "0.1",
                 "--vlb-weight", "0.0001", "--t0-term", "discretized", "--sampler", "ddpm",
                 "--inference-steps", "100", "--temperature", "1", "--lr", "1e-4"]) == 0
    ck = load_checkpoint(out / "last.pt")
    assert tuple(ck["train_config"]["adam_betas"]) == (0.95, 0.999)
    assert ck["optimizer"]["param_groups"][0]["betas"] == (0.95, 0.999)
    assert ck["ema"]["power"] == 0.75 and ck["ema"]["max_decay"] == 0.9999
    d = ck["policy_config"]["diffusion"]
    assert (d["input_perturbation"], d["vlb_weight"], d["t0_term"], d["sampler"], d["num_inference_steps"],
            d["init_noise_temperature"]) == (0.1, 0.0001, "discretized", "ddpm", 100, 1.0)
    # a resume may change the loss-shaping and sampling settings, not the optimiser's
    assert main(["policy", "train", "--data", str(demo_file), "--variant", "dp", "--out", str(out), "--steps", "3",
                 "--resume", "--input-perturbation", "0", "--sampler", "ddim", "--eval-every", "0"]) == 0
    d = load_checkpoint(out / "last.pt")["policy_config"]["diffusion"]
    assert d["input_perturbation"] == 0.0 and d["sampler"] == "ddim" and d["t0_term"] == "discretized"
    capsys.readouterr()
    assert main(["policy", "train", "--data", str(demo_file), "--variant", "dp", "--out", str(out), "--steps", "4",
                 "--resume", "--adam-betas", "0.9,0.99"]) == 2
    assert "adam_betas" in capsys.readouterr().err


def test_old_config_dicts_load_with_todays_behaviour(run_dir, demo_file, tmp_path):
    ck = load_checkpoint(run_dir / "last.pt")
    pd, td = ck["policy_config"], ck["train_config"]
    for k in ("input_perturbation", "t0_term", "t0_bin_width"):
        pd["diffusion"].pop(k)
    for k in ("ema_power", "adam_betas"):
        td.pop(k)
    ck["ema"].pop("power")
    d = policy_config_from_dict(pd).diffusion
    assert (d.input_perturbation, d.t0_term) == (0.0, "gaussian")
    t = train_config_from_dict(td)
    assert t.ema_power == 0.0 and tuple(t.adam_betas) == (0.9, 0.999)  # torch's AdamW defaults
    # such a run resumes, with the old EMA rule and betas
    old = tmp_path / "old"
    old.mkdir()
    save_checkpoint(old / "last.pt", {k: v for k, v in ck.items() if k not in ("format", "version")})
    tr = train(demo_file, "ours", old, steps=7, resume=True, progress=False, evaluator=None)
    assert tr.ema.power == 0.0 and tr.opt.param_groups[0]["betas"] == (0.9, 0.999) and tr.step == 7
    # the shipped checkpoints (written before the fields) load and keep their sampling
    pol = load_policy_from_checkpoint(ROOT / "fixtures" / "policy" / "ours_legacy.pt")
    assert pol.model.diffusion.cfg.t0_term == "gaussian" and pol.model.diffusion.cfg.ddim_eta == 0.0


def test_config_validation_names_the_field():
    for bad, field in (({"input_perturbation": -0.1}, "input_perturbation"), ({"t0_term": "clamp"}, "t0_term"),
                       ({"ddim_eta": 1.5}, "ddim_eta"), ({"vlb_weight": float("nan")}, "vlb_weight"),
                       ({"t0_bin_width": 0.0}, "t0_bin_width"), ({"num_inference_steps": 0}, "num_inference_steps")):
        with pytest.raises(ConfigError, match=field):
            DiffusionConfig(**bad).validate()
    for bad, field in (({"ema_power": -1.0}, "ema_power"), ({"ema_max_decay": 1.0}, "ema_max_decay"),
                       ({"adam_betas": (0.9, 1.0)}, "adam_betas"), ({"adam_betas": (0.9,)}, "adam_betas")):
        with pytest.raises(ConfigError, match=field):
            TrainConfig(**bad).validate()


# ---- samplers at inference ------------------------------------------------------------------
def test_with_sampling_overrides_and_validates():
    base = DiffusionConfig()
    d = with_sampling(base, sampler="ddpm", num_steps=20, temperature=1.0)
    assert (d.sampler, d.num_inference_steps, d.init_noise_temperature, d.vlb_weight) == ("ddpm", 20, 1.0, 0.001)
    assert with_sampling(base) == base and with_sampling(base, eta=0.5).ddim_eta == 0.5
    with pytest.raises(ConfigError, match="ddim sampler only"):
        with_sampling(base, sampler="ddpm", eta=0.5)
    with pytest.raises(ConfigError, match="ddim_eta"):
        with_sampling(base, eta=2.0)
    with pytest.raises(ConfigError, match="sampler"):
        with_sampling(base, sampler="euler")


def test_ddim_eta_is_stochastic_and_eta_zero_deterministic():
    diff = GaussianDiffusion(DiffusionConfig(num_train_timesteps=50, learn_sigma=False, num_inference_steps=5))
    fn = lambda x, tt: 0.5 * x  # noqa: E731
    draw = lambda eta, seed: GaussianDiffusion(dataclasses.replace(diff.cfg, ddim_eta=eta)).sample(  # noqa: E731
        fn, (2, 8, 3), torch.Generator().manual_seed(seed))
    assert torch.equal(draw(0.0, 0), draw(0.0, 0)) and torch.equal(draw(1.0, 0), draw(1.0, 0))
    assert not torch.allclose(draw(0.0, 0), draw(1.0, 0))  # the extra noise changes the path
    assert torch.isfinite(draw(1.0, 1)).all() and draw(1.0, 1).abs().max() <= 1.0 + 1e-6


def test_respaced_ddpm_uses_the_learned_range_of_the_respaced_schedule():
    diff = GaussianDiffusion(DiffusionConfig(num_train_timesteps=100))
    sched = diff.schedule.respaced(10)
    ab = diff.schedule.alphas_cumprod_np[sched.timestep_map]
    beta = 1 - ab / np.append(1.0, ab[:-1])
    post = beta * (1 - np.append(1.0, ab[:-1])) / (1 - ab)
    x = torch.zeros(10, 4, 2)
    k = torch.arange(10)
    for v, expect in ((1.0, np.log(beta)), (-1.0, np.log(np.append(post[1], post[1:])))):
        _, logvar, _ = diff.p_mean_variance(sched, torch.zeros_like(x), torch.full_like(x, v), x, k, clip=True)
        assert np.allclose(logvar[:, 0, 0].numpy(), expect, rtol=1e-5)
    # the network sees the kept training timesteps
    assert sched.model_timesteps.tolist()[0] == 0 and sched.model_timesteps.tolist()[-1] == 99


def test_eval_sampler_override_cli(run_dir, capsys):
    args = ["policy", "eval", "--checkpoint", str(run_dir / "last.pt"), "--seeds", "5000", "--max-steps", "4", "--json"]
    assert main(args + ["--sampler", "ddim", "--eta", "0.5", "--inference-steps", "3", "--temperature", "1"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["sampling"] == {"sampler": "ddim", "inference_steps": 3, "temperature": 1.0, "eta": 0.5, "candidates": 1,
                               "candidates_kept": 1, "cut_after": 4, "precision": "fp32"}
    assert main(args + ["--sampler", "ddpm", "--denoise-steps", "5"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["sampling"]["sampler"] == "ddpm" and res["sampling"]["inference_steps"] == 5
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["sampling"]["sampler"] == "ddim"  # the checkpoint's own
    assert main(args + ["--sampler", "ddpm", "--eta", "0.3"]) == 2
    assert "ddim sampler only" in capsys.readouterr().err
    assert main(args + ["--candidates", "3"]) == 0  # best-of-3 plans on an ours checkpoint
    assert json.loads(capsys.readouterr().out)["sampling"]["candidates"] == 3
    from policy.diffusion.precision import native_bf16

    assert main(args + ["--precision", "bf16"]) == 0  # fp32 where the CPU lacks native bfloat16
    assert json.loads(capsys.readouterr().out)["sampling"]["precision"] == ("bf16" if native_bf16() else "fp32")
    for bad in ("0", "257", "two"):
        assert main(args + ["--candidates", bad]) == 2  # the flag and its range named, no traceback
        assert "--candidates must be" in capsys.readouterr().err


# ---- select ---------------------------------------------------------------------------------
def test_list_snapshots_dedupes_last(run_dir):
    snaps = selection.list_snapshots(run_dir)
    assert [s.step for s in snaps] == [2, 4, 6]
    assert [s.path.name for s in snaps] == ["ema_0000002.pt", "ema_0000004.pt", "ema_0000006.pt"]


def test_best_row_ranking():
    rows = [{"step": 2, "success_rate": 0.5, "mean_score": 0.9}, {"step": 4, "success_rate": 0.6, "mean_score": 0.1},
            {"step": 6, "success_rate": 0.6, "mean_score": 0.1}, {"step": 8, "success_rate": 0.6, "mean_score": 0.05}]
    assert selection.best_row(rows)["step"] == 6  # success, then score, then the later step
    assert selection.best_row(rows[:1] + rows[3:])["step"] == 8


def test_select_picks_and_exports_the_best_on_a_fake_evaluator(run_dir, tmp_path, monkeypatch, capsys):
    scores = {2: (0.5, 0.8), 4: (0.5, 0.9), 6: (0.25, 0.99)}
    calls = []

    def fake(snap, seeds, max_steps, sampling, progress=False):
        calls.append((snap.step, tuple(seeds), max_steps, sampling))
        sr, ms = scores[snap.step]
        return {"step": snap.step, "path": str(snap.path), "success_rate": sr, "mean_score": ms, "episodes": len(seeds),
                "mean_steps": 1.0}

    monkeypatch.setattr(selection, "evaluate_snapshot", fake)
    out = tmp_path / "best.pt"
    assert main(["policy", "select", "--run", str(run_dir), "--seeds", "1000-1003", "--max-steps", "50",
                 "--out", str(out), "--json", "--sampler", "ddpm", "--inference-steps", "10"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert [r["step"] for r in res["rows"]] == [2, 4, 6] and res["best"]["step"] == 4
    assert calls[0][1:] == ((1000, 1001, 1002, 1003), 50, {"diffusion": {"sampler": "ddpm", "num_steps": 10}})
    ck = load_checkpoint(out)
    assert ck["step"] == 4 and "model" not in ck and "optimizer" not in ck
    assert ck["exported_from"].endswith("ema_0000004.pt") and ck["selection"]["seeds"][0] == 1000
    assert ck["policy_config"]["diffusion"]["sampler"] == "ddpm"  # judged with it, so shipped with it
    assert ck["policy_config"]["diffusion"]["num_inference_steps"] == 10
    # the table
    assert main(["policy", "select", "--run", str(run_dir), "--seeds", "1000"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split() == ["stage", "step", "success", "score", "file"] and "<- best" in table[2]


def _two_runs(run_dir: Path, tmp_path: Path) -> tuple[Path, Path]:
    """run_dir and a copy of it (a second training seed, as far as selection can tell)."""
    import shutil

    other = tmp_path / "run_s1"
    shutil.copytree(run_dir, other)
    return run_dir, other


def _fake_rows(monkeypatch, scores, calls):
    """Replace the rollouts: ``scores[(run folder name, step, first seed)]`` = (success rate, mean score)."""
    def fake(snap, seeds, max_steps, sampling, progress=False):
        calls.append((snap.path.parent.name, snap.step, seeds[0], len(seeds)))
        sr, ms = scores[(snap.path.parent.name, snap.step, seeds[0])]
        return {"step": snap.step, "path": str(snap.path), "train_seed": 0, "successes": round(sr * len(seeds)),
                "success_rate": sr, "mean_score": ms, "episodes": len(seeds), "mean_steps": 1.0}

    monkeypatch.setattr(selection, "evaluate_snapshot", fake)


def test_select_screens_runs_then_confirms_against_the_incumbent(run_dir, tmp_path, monkeypatch, capsys):
    """Two runs at steps 2 and 6 screened on 1000-1003; the best (run_s1, step 6) beats the
    incumbent on the fresh seeds 1004-1007 and is exported with every row and both stages' seeds."""
    a, b = _two_runs(run_dir, tmp_path)
    incumbent = tmp_path / "shipped.pt"
    export_checkpoint(a / "ema_0000004.pt", incumbent)
    calls: list = []
    screen = {(a.name, 2, 1000): (0.25, 0.9), (a.name, 6, 1000): (0.5, 0.7),
              (b.name, 2, 1000): (0.5, 0.6), (b.name, 6, 1000): (0.5, 0.8)}
    # on the fresh seeds the challenger has more successes (a lower score does not matter)
    _fake_rows(monkeypatch, {**screen, (b.name, 6, 1004): (0.75, 0.8), (incumbent.parent.name, 4, 1004): (0.5, 0.99)}, calls)
    out = tmp_path / "best.pt"
    assert main(["policy", "select", "--run", str(a), "--run", str(b), "--steps", "2,6", "--seeds", "1000-1003",
                 "--confirm-seeds", "1004-1007", "--against", str(incumbent), "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert [(Path(r["path"]).parent.name, r["step"]) for r in res["rows"]] == [(a.name, 2), (b.name, 2), (a.name, 6), (b.name, 6)]
    assert (Path(res["best"]["path"]).parent.name, res["best"]["step"]) == (b.name, 6)  # 0.5, then score 0.8 > 0.7
    assert not res["kept_incumbent"] and res["chosen"]["successes"] == 3 and res["chosen"]["role"] == "challenger"
    assert sorted(c[2] for c in calls) == [1000] * 4 + [1004] * 2  # the screen, then two on the fresh seeds
    sel = load_checkpoint(out)["selection"]
    assert sel["seeds"] == list(range(1000, 1008)) and sel["step"] == 6
    assert [r["stage"] for r in sel["rows"]] == ["screen"] * 4 + ["confirm"] * 2
    assert load_checkpoint(out)["exported_from"] == str(b / "ema_0000006.pt")


def test_select_keeps_the_incumbent_on_a_tie(run_dir, tmp_path, monkeypatch, capsys):
    a, b = _two_runs(run_dir, tmp_path)
    incumbent = tmp_path / "shipped.pt"
    export_checkpoint(a / "ema_0000004.pt", incumbent)
    _fake_rows(monkeypatch, {(a.name, 6, 1000): (0.5, 0.7), (b.name, 6, 1000): (0.25, 0.9),
                             (a.name, 6, 1004): (0.5, 0.8), (incumbent.parent.name, 4, 1004): (0.5, 0.8)}, [])
    out = tmp_path / "best.pt"
    assert main(["policy", "select", "--run", str(a), "--run", str(b), "--steps", "6", "--seeds", "1000-1003",
                 "--confirm-seeds", "1004-1007", "--against", str(incumbent), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "kept " + str(incumbent) in captured.err and "nothing exported" in captured.err
    assert not out.exists()  # a tie is no win: nothing replaces the incumbent
    lines = captured.out.splitlines()
    assert lines[-1].split()[:2] == ["confirm", "4"] and "<- chosen" in lines[-1]


def test_select_confirmation_inputs_are_checked(run_dir, tmp_path):
    with pytest.raises(S2RError, match="share 2 seed"):
        selection.check_fresh_seeds([1000, 1001, 1002], [1001, 1002, 1003])
    assert selection.check_fresh_seeds([1000], [1001, 1002]) == [1001, 1002]
    with pytest.raises(S2RError, match="test seed"):
        selection.check_fresh_seeds([1000], [100000])
    with pytest.raises(S2RError, match=r"no snapshot at step\(s\) 5, 7 \(it has 2, 4, 6\)"):
        selection.list_snapshots(run_dir, [2, 5, 7])
    assert [s.step for s in selection.list_snapshots(run_dir, [6, 2])] == [2, 6]
    with pytest.raises(S2RError, match="is the screen's best itself"):
        selection.confirm_best({"step": 6, "path": str(run_dir / "ema_0000006.pt")}, run_dir / "ema_0000006.pt", [1004])


def test_select_end_to_end(run_dir, tmp_path, capsys):
    """Real rollouts: 1 seed, 4 steps, one and two workers give the same rows."""
    outs = []
    for workers in ("1", "2"):
        out = tmp_path / f"best{workers}.pt"
        assert main(["policy", "select", "--run", str(run_dir), "--seeds", "5000", "--max-steps", "4",
                     "--workers", workers, "--out", str(out), "--json"]) == 0
        cap = capsys.readouterr()
        res = json.loads(cap.out)
        outs.append(res)
        assert out.is_file() and load_checkpoint(out)["step"] == res["best"]["step"]
        if workers == "2":  # the workers report each episode: a bar over all 3 snapshots' episodes
            assert re.search(r"episodes: 100%.*\b3/3\b", cap.err), cap.err[-500:]
    assert [r["step"] for r in outs[0]["rows"]] == [2, 4, 6]
    assert outs[0]["rows"] == outs[1]["rows"] and all(r["episodes"] == 1 for r in outs[0]["rows"])
    # a real confirmation: the screen's best against an incumbent on one fresh seed
    out = tmp_path / "confirmed.pt"
    assert main(["policy", "select", "--run", str(run_dir), "--steps", "2,6", "--seeds", "5000", "--max-steps", "4",
                 "--confirm-seeds", "5001", "--against", str(tmp_path / "best1.pt"), "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    roles = {r["role"]: r for r in res["confirm_rows"]}
    assert set(roles) == {"challenger", "incumbent"} and all(r["episodes"] == 1 for r in res["confirm_rows"])
    won = (roles["challenger"]["success_rate"], roles["challenger"]["mean_score"]) > (
        roles["incumbent"]["success_rate"], roles["incumbent"]["mean_score"])
    assert res["kept_incumbent"] is (not won) and out.is_file() is won


def test_select_with_candidates_exports_them(run_dir, tmp_path, capsys):
    out = tmp_path / "best_c2.pt"
    assert main(["policy", "select", "--run", str(run_dir), "--seeds", "5000", "--max-steps", "4", "--candidates", "2",
                 "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["sampling"] == {"candidates": 2}
    assert load_checkpoint(out)["policy_config"]["diffusion"]["num_candidates"] == 2


def test_select_refuses_test_seeds_and_empty_runs(tmp_path, run_dir):
    with pytest.raises(S2RError, match="test seed"):
        selection.check_validation_seeds([5000, 100049])
    assert selection.check_validation_seeds([99999, 100050]) == [99999, 100050]
    with pytest.raises(S2RError, match="no ema_<step>.pt or last.pt"):
        selection.list_snapshots(tmp_path)
    with pytest.raises(S2RError, match="not a folder"):
        selection.list_snapshots(tmp_path / "nope")
    assert main(["policy", "select", "--run", str(run_dir), "--seeds", "1000", "--out",
                 str(run_dir / "ema_0000002.pt")]) == 2


def test_export_writes_the_precision_into_the_checkpoint(run_dir, tmp_path, capsys):
    out = tmp_path / "bf16.pt"
    assert main(["policy", "export", "--checkpoint", str(run_dir / "last.pt"), "--out", str(out),
                 "--precision", "bf16"]) == 0
    assert "precision=bf16" in capsys.readouterr().err
    assert policy_config_from_dict(load_checkpoint(out)["policy_config"]).diffusion.precision == "bf16"
    assert policy_config_from_dict(load_checkpoint(run_dir / "last.pt")["policy_config"]).diffusion.precision == "fp32"
