"""Diffusion policy: networks, diffusion process, normaliser, samplers, closed-loop wrapper."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy.diffusion.config import DiffusionConfig, InverseDynamicsConfig, PolicyConfig, UNetConfig
from policy.diffusion.gaussian_diffusion import GaussianDiffusion
from policy.diffusion.model import DiffusionPolicyModel
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.runtime import DiffusionPolicy
from policy.diffusion.schedule import NoiseSchedule
from policy.diffusion.timestep_sampler import InferenceStepsSampler, LossAwareSampler, make_timestep_sampler
from policy.diffusion.unet1d import ConditionalUNet1D
from s2r.core.errors import ConfigError

torch.set_num_threads(1)


def tiny_cfg(variant: str = "ours", **kw) -> PolicyConfig:
    return PolicyConfig(
        variant=variant,
        unet=UNetConfig(down_dims=(8, 16), step_embed_dim=16, n_groups=4),
        inverse=InverseDynamicsConfig(hidden_dims=(32,)),
        **kw,
    )


@pytest.fixture(scope="module")
def norms() -> tuple[Normalizer, Normalizer]:
    rs = np.random.RandomState(0)
    return Normalizer.fit(rs.rand(100, 30) * 512), Normalizer.fit(rs.rand(100, 2) * 512)


def test_unet_shapes_and_learned_sigma_channels():
    cfg = UNetConfig(down_dims=(8, 16, 32), step_embed_dim=16, n_groups=4)
    net = ConditionalUNet1D(30, 60, 60, cfg)
    out = net(torch.randn(3, 16, 30), torch.tensor([0, 5, 99]), torch.randn(3, 60))
    assert out.shape == (3, 16, 60)
    with pytest.raises(ValueError):
        net(torch.randn(1, 16, 30), torch.tensor([0]))


@pytest.mark.parametrize("variant", ["ours", "ours-no-inv", "dp"])
def test_plan_shapes_all_variants(variant, norms):
    torch.manual_seed(0)
    model = DiffusionPolicyModel(tiny_cfg(variant)).eval()
    obs = torch.rand(2, 2, 30) * 512
    acts = model.plan_actions(obs, *norms, torch.Generator().manual_seed(0), num_steps=3)
    assert acts.shape == (2, 4, 2)
    assert torch.isfinite(acts).all()


def test_inpainting_keeps_observed_states_exactly(norms):
    torch.manual_seed(0)
    model = DiffusionPolicyModel(tiny_cfg("ours")).eval()
    obs = torch.rand(2, 2, 30) * 2 - 1
    for sampler in ("ddim", "ddpm", "dpmpp2m"):
        out = model.plan(obs, torch.Generator().manual_seed(1), sampler=sampler, num_steps=5)
        assert torch.equal(out["states"][:, :2], obs)
        assert not torch.equal(out["states"][:, 2:4], out["states"][:, :2])


def test_normalizer_round_trip_numpy_and_torch():
    rs = np.random.RandomState(1)
    x = rs.rand(50, 4) * [512, 10, 1, 0] + [0, -5, 3, 7]  # last dimension is constant
    n = Normalizer.fit(x)
    z = n.normalize(x)
    assert np.abs(z[:, :3]).max() <= 1.0 + 1e-6 and np.allclose(z[:, :3].min(0), -1) and np.allclose(z[:, :3].max(0), 1)
    assert np.allclose(z[:, 3], 0.0)
    assert np.allclose(n.unnormalize(z), x, atol=1e-3)
    t = torch.as_tensor(x, dtype=torch.float32)
    assert torch.allclose(n.unnormalize(n.normalize(t)), t, atol=1e-3)
    n2 = Normalizer.from_state_dict(n.state_dict())
    assert np.array_equal(n2.offset, n.offset) and np.array_equal(n2.scale, n.scale)


@pytest.mark.parametrize("sampler,steps", [("ddim", 2), ("ddim", 8), ("ddpm", 4), ("dpmpp2m", 6)])
def test_few_step_sampling_is_finite_and_bounded(sampler, steps):
    torch.manual_seed(0)
    model = DiffusionPolicyModel(tiny_cfg("dp")).eval()
    out = model.plan(torch.rand(3, 2, 30) * 2 - 1, torch.Generator().manual_seed(0), sampler=sampler, num_steps=steps,
                     temperature=0.3)
    seq = out["action_seq"]
    assert seq.shape == (3, 16, 2) and torch.isfinite(seq).all()
    assert seq.abs().max() <= 1.0 + 1e-5  # clipped x0: every sampler's last step lands on it


def _gaussian_data_diffusion(mu: float, s: float):
    """A 100-step cosine diffusion whose data are N(mu, s^2) per entry, with the exact x_0
    predictor E[x_0 | x_t] as its "network", and the exact probability-flow ODE map from
    x at the top training step to x_0: with xbar = x / sqrt(ab), sbar^2 = (1 - ab) / ab,
    (xbar - mu) / sqrt(s^2 + sbar^2) is constant along the ODE."""
    diff = GaussianDiffusion(DiffusionConfig(prediction_type="sample", learn_sigma=False, clip_sample=False))
    ac = torch.as_tensor(diff.schedule.alphas_cumprod_np)

    def net(x, t):
        ab = ac[t].reshape(-1, 1, 1).to(x.dtype)
        return mu + s**2 * ab.sqrt() / (ab * s**2 + 1 - ab) * (x - ab.sqrt() * mu)

    def exact(xT):
        ab = float(ac[-1])
        return mu + s * (xT / ab**0.5 - mu) / (s**2 + (1 - ab) / ab) ** 0.5

    return diff, net, exact


def test_dpm_solver_reaches_the_exact_ode_solution_in_fewer_steps_than_ddim():
    diff, net, exact = _gaussian_data_diffusion(0.3, 0.2)
    shape = (64, 4, 3)
    xT = torch.randn(shape, generator=torch.Generator().manual_seed(0))
    ref = exact(xT)
    err = {}
    for sampler in ("ddim", "dpmpp2m"):
        for n in (4, 6, 8):
            x0 = diff.sample(net, shape, torch.Generator().manual_seed(0), sampler=sampler, num_steps=n, temperature=1.0)
            err[sampler, n] = float((x0 - ref).abs().mean())
    for n in (4, 6, 8):
        assert err["dpmpp2m", n] < 0.6 * err["ddim", n], err
    assert err["ddim", 8] < err["ddim", 4]  # the reference is the limit both converge to
    assert err["dpmpp2m", 6] < 0.01 < err["ddim", 8]
    # two steps (one from noise, one onto t = 0) are first order: DDIM's step in another form
    two = [diff.sample(net, shape, torch.Generator().manual_seed(0), sampler=s, num_steps=2) for s in ("ddim", "dpmpp2m")]
    assert torch.allclose(two[0], two[1], atol=1e-5)


def test_an_unknown_sampler_is_refused_by_name():
    diff, net, _ = _gaussian_data_diffusion(0.0, 1.0)
    with pytest.raises(ConfigError, match="'heun'.*ddim, ddpm, dpmpp2m"):
        diff.sample(net, (1, 2, 3), sampler="heun")


def test_respaced_schedule_keeps_endpoints():
    s = NoiseSchedule.make("cosine", 100)
    r = s.respaced(8)
    assert r.num_steps == 8 and r.timestep_map[0] == 0 and r.timestep_map[-1] == 99
    assert np.allclose(r.alphas_cumprod_np, s.alphas_cumprod_np[r.timestep_map])
    assert float(r.betas.max()) < 1.0 and float(r.betas.min()) > 0.0


def test_one_step_schedule_starts_from_the_last_training_step():
    s = NoiseSchedule.make("cosine", 100)
    r = s.respaced(1)
    assert r.num_steps == 1 and list(r.timestep_map) == [99]
    diff = GaussianDiffusion(DiffusionConfig(prediction_type="sample", learn_sigma=False, clip_sample=False))
    seen = []
    target = torch.full((2, 8, 3), 0.25)

    def net(x, t):
        seen.append(t.tolist())
        return target

    x0 = diff.sample(net, (2, 8, 3), torch.Generator().manual_seed(0), sampler="ddim", num_steps=1)
    assert seen == [[99, 99]]  # the network is asked at pure noise, once
    assert torch.allclose(x0, target)  # and its x_0 is the plan


def test_vlb_uses_the_same_forward_pass_and_trains_only_the_variance():
    diff = GaussianDiffusion(DiffusionConfig(num_train_timesteps=50))
    net = ConditionalUNet1D(3, 6, 0, UNetConfig(down_dims=(8, 16), step_embed_dim=16, n_groups=4))
    calls = []

    def fn(x, t):
        calls.append(1)
        return net(x, t)

    x0 = torch.rand(4, 8, 3) * 2 - 1
    t = torch.tensor([0, 1, 20, 49])
    terms = diff.training_losses(fn, x0, t, torch.randn_like(x0))
    assert len(calls) == 1
    assert terms["vb"].shape == (4,) and torch.isfinite(terms["loss"]).all()
    # vb's gradient reaches the output only through the variance channels
    out = net(x0, t).detach().requires_grad_(True)
    terms = diff.training_losses(lambda x, tt: out, x0, t, torch.randn_like(x0))
    terms["vb"].sum().backward()
    assert out.grad[..., :3].abs().max() == 0 and out.grad[..., 3:].abs().max() > 0


def test_loss_aware_sampler_importance_weights():
    s = LossAwareSampler(10, history=2)
    g = torch.Generator().manual_seed(0)
    assert np.allclose(s.weights(), 0.1)
    for _ in range(3):  # fill every timestep's history: loss grows with t
        t = torch.arange(10)
        s.update(t, (t + 1).double())
    w = s.weights()
    assert s.warmed_up and w[9] > 5 * w[0] and abs(w.sum() - 1) < 1e-9
    t, iw = s.sample(20000, g)
    # E_p[1 / (T p_t)] = 1: the importance-weighted loss stays unbiased
    assert abs(float(iw.mean()) - 1.0) < 0.05
    assert float((t == 9).float().mean()) > float((t == 0).float().mean()) * 5


def test_inference_steps_sampler_draws_only_the_respaced_timesteps_with_weight_one():
    from policy.diffusion.schedule import NoiseSchedule

    keep = NoiseSchedule.make("cosine", 100).respaced(8).timestep_map
    assert keep.tolist() == [0, 14, 28, 42, 57, 71, 85, 99]  # the points an 8-step DDIM plan visits
    s = make_timestep_sampler("inference-steps", 100, keep)
    t, w = s.sample(16000, torch.Generator().manual_seed(0))
    counts = torch.bincount(t, minlength=100)
    assert set(counts.nonzero().flatten().tolist()) == set(keep.tolist())
    assert abs(float(counts[99]) / 16000 - 0.125) < 0.01  # t = 99: 1/8 of the draws
    assert torch.equal(w, torch.ones(16000))  # deliberately not importance-weighted
    assert abs(s.weights().sum() - 1.0) < 1e-12 and s.weights()[50] == 0.0
    with pytest.raises(ValueError, match="must lie in"):
        InferenceStepsSampler(100, np.array([0, 100]))
    with pytest.raises(Exception, match="inference-steps"):
        make_timestep_sampler("inference-steps", 100)  # needs the sampler's timesteps


def test_policy_protocol_replans_every_T_a_steps(norms):
    torch.manual_seed(0)
    model = DiffusionPolicyModel(tiny_cfg("ours"))
    pol = DiffusionPolicy(model, *norms, num_steps=2)
    pol.reset()
    acts = [pol.act(np.full(30, 200.0), None) for _ in range(9)]
    assert all(a.shape == (2,) and np.isfinite(a).all() for a in acts)
    assert len(pol.latencies_ms) == 3  # steps 0, 4, 8
    eager = DiffusionPolicy(model, *norms, num_steps=2, trace=False)
    pol.reset(seed=3)
    eager.reset(seed=3)
    assert np.allclose(pol.act(np.full(30, 100.0)), eager.act(np.full(30, 100.0)), atol=1e-5)


def test_action_steps_override_sets_the_replanning_interval(norms):
    torch.manual_seed(0)
    pol = DiffusionPolicy(DiffusionPolicyModel(tiny_cfg("ours")), *norms, num_steps=2, action_steps=2)
    pol.reset()
    for _ in range(9):
        pol.act(np.full(30, 200.0), None)
    assert pol.cfg.T_a == 2 and len(pol.latencies_ms) == 5  # steps 0, 2, 4, 6, 8
    # T_p = 16, T_s = 2, T_f = 2: the inverse model reaches index 15 for 13 actions, not 14
    assert DiffusionPolicy(DiffusionPolicyModel(tiny_cfg("ours")), *norms, action_steps=13).cfg.T_a == 13
    with pytest.raises(ConfigError, match="action steps 14: T_p = 16 too short"):
        DiffusionPolicy(DiffusionPolicyModel(tiny_cfg("ours")), *norms, action_steps=14)
    with pytest.raises(ConfigError, match="action steps 0"):
        DiffusionPolicy(DiffusionPolicyModel(tiny_cfg("dp")), *norms, action_steps=0)


def test_config_validation_names_the_problem():
    with pytest.raises(ConfigError, match="T_p"):
        DiffusionPolicyModel(tiny_cfg("ours", T_p=6))
    with pytest.raises(ConfigError, match="variant"):
        PolicyConfig(variant="bc").validate()


@pytest.mark.parametrize("kind", ["epsilon", "sample", "v"])
def test_prediction_types_recover_x0_from_their_exact_target(kind):
    diff = GaussianDiffusion(DiffusionConfig(prediction_type=kind))
    g = torch.Generator().manual_seed(0)
    x0 = torch.rand(4, 8, 3, generator=g) * 2 - 1
    noise = torch.randn(x0.shape, generator=g)
    t = torch.tensor([0, 10, 50, 98])
    x_t = diff.q_sample(x0, t, noise)
    x0_hat = diff.predict_x0(diff.schedule, diff.target(x0, noise, t), x_t, t)
    assert torch.allclose(x0_hat, x0, atol=1e-4)


def test_pusher_loss_weight_is_a_weighted_mean_over_entries():
    from policy.diffusion.gaussian_diffusion import _masked_mean

    x = torch.zeros(1, 2, 3)
    x[0, :, 2] = 4.0  # squared error 4 on the last entry only
    w = torch.tensor([1.0, 1.0, 2.0])
    assert float(_masked_mean(x, None)) == pytest.approx(4.0 / 3.0)
    assert float(_masked_mean(x, None, w)) == pytest.approx(4.0 * 2.0 / 4.0)
    known = torch.tensor([True, False]).reshape(1, 2, 1)  # step 0 observed: not scored
    x[0, 1, 2] = 0.0
    assert float(_masked_mean(x, ~known, w)) == pytest.approx(0.0)
    cfg = PolicyConfig(variant="ours", pusher_loss_weight=8.0)
    ew = DiffusionPolicyModel(cfg).entry_weights
    assert ew.shape == (30,) and ew[28:].tolist() == [8.0, 8.0] and ew[:28].eq(1.0).all()
    assert DiffusionPolicyModel(PolicyConfig(variant="dp", pusher_loss_weight=8.0)).entry_weights.eq(1.0).all()
    model = DiffusionPolicyModel(cfg)
    assert "entry_weights" not in model.state_dict()  # checkpoints unchanged
    g = torch.Generator().manual_seed(0)
    S, A = torch.randn(4, 16, 30, generator=g), torch.randn(4, 16, 2, generator=g)
    t, noise = torch.tensor([3, 20, 50, 90]), torch.randn(4, 16, 30, generator=g)
    weighted = model.compute_losses(S, A, t, noise)["mse"]
    model.entry_weights = torch.ones(30)
    plain = model.compute_losses(S, A, t, noise)["mse"]
    assert not torch.allclose(weighted, plain)  # the weights reach L_pred
    with pytest.raises(ConfigError, match="pusher_loss_weight"):
        PolicyConfig(pusher_loss_weight=0.0).validate()


def test_relative_states_round_trip_and_span_the_clip_range():
    cfg = PolicyConfig(variant="ours", relative_states=True, unet=UNetConfig(down_dims=(8, 16)))
    m = DiffusionPolicyModel(cfg)
    g = torch.Generator().manual_seed(3)
    walk = torch.cumsum(0.05 * torch.randn(20, 16, 30, generator=g), dim=1) + torch.rand(20, 1, 30, generator=g) - 0.5
    gain = m.fit_relative_gain(walk)
    x = m.to_diffused(walk)
    span = x.abs().amax(dim=0)
    other = [k for k in range(16) if k != cfg.T_s - 1]
    assert torch.allclose(span[other], torch.ones(15, 30), atol=1e-5)  # every step and entry spans [-1, 1]
    assert torch.equal(x[:, cfg.T_s - 1], torch.zeros(20, 30))  # the current state is the origin
    assert torch.allclose(m.from_diffused(x, walk[:, : cfg.T_s]), walk, atol=1e-5)
    # a random walk: the next step is resolved finer than the last (spans grow like sqrt(k))
    assert gain.shape == (16, 30) and bool((gain[cfg.T_s] > gain[-1]).all())
    # the observed part is what the sampler inpaints: the same map applied to the observation alone
    assert torch.allclose(m.to_diffused(walk[:, : cfg.T_s]), x[:, : cfg.T_s])


def test_pusher_relative_cond_adds_each_keypoint_minus_the_pusher():
    cfg = PolicyConfig(variant="ours", pusher_relative_cond=True, unet=UNetConfig(down_dims=(8, 16)))
    assert cfg.cond_dim == 2 * (30 + 28) and PolicyConfig().cond_dim == 60
    m = DiffusionPolicyModel(cfg)
    obs = torch.randn(3, cfg.T_s, 30, generator=torch.Generator().manual_seed(1))
    g = m._cond(obs).view(3, cfg.T_s, 58)
    assert torch.equal(g[..., :30], obs)  # the states themselves come first
    rel = (obs[..., :28].reshape(3, cfg.T_s, 14, 2) - obs[..., None, 28:30]).reshape(3, cfg.T_s, 28)
    assert torch.allclose(g[..., 30:], rel)
    # the pusher anywhere in the state: the pairs before and after it keep their axes
    mid = PolicyConfig(variant="dp", pusher_relative_cond=True, pusher_index=2, state_dim=6, action_dim=2,
                       unet=UNetConfig(down_dims=(8, 16)))
    o = torch.tensor([[[1.0, 2.0, 10.0, 20.0, 5.0, 7.0]] * mid.T_s])
    assert DiffusionPolicyModel(mid)._cond(o).view(mid.T_s, 10)[0, 6:].tolist() == [-9.0, -18.0, -5.0, -13.0]
    # the network sees the condition: planning with it runs and the U-Net's FiLM input is 116 wide
    states, actions = torch.randn(4, 16, 30), torch.randn(4, 16, 2)
    terms = m.compute_losses(states, actions, torch.tensor([1, 5, 9, 50]), torch.randn(4, 16, 30))
    assert terms["mse"].shape == (4,) and m.unet.global_cond_dim == 116
    with pytest.raises(ConfigError, match="pusher_relative_cond needs obs_global_cond"):
        PolicyConfig(pusher_relative_cond=True, obs_global_cond=False).validate()
    with pytest.raises(ConfigError, match="must be even"):
        PolicyConfig(pusher_relative_cond=True, pusher_index=27).validate()
