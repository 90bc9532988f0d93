"""The U-Net's inference precision (``diffusion.precision``, policy.diffusion.precision):
the config field, the bf16 autocast wrapper, the traced and eager paths, and the fp32
fallback on a CPU without native bfloat16."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import policy.diffusion.runtime as runtime
from policy.diffusion.config import (
    DiffusionConfig,
    InverseDynamicsConfig,
    PolicyConfig,
    UNetConfig,
    policy_config_from_dict,
    to_dict,
    with_sampling,
)
from policy.diffusion.model import DiffusionPolicyModel
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.precision import Bf16Autocast, at_precision, native_bf16
from policy.diffusion.runtime import DiffusionPolicy
from s2r.core.errors import ConfigError

torch.set_num_threads(1)


def _model(precision: str = "fp32") -> DiffusionPolicyModel:
    torch.manual_seed(0)
    cfg = PolicyConfig(variant="ours", unet=UNetConfig(down_dims=(8, 16), step_embed_dim=16, n_groups=4),
                       inverse=InverseDynamicsConfig(hidden_dims=(32,)),
                       diffusion=DiffusionConfig(num_candidates=3, precision=precision))
    return DiffusionPolicyModel(cfg).eval()


@pytest.fixture(scope="module")
def norms() -> tuple[Normalizer, Normalizer]:
    rs = np.random.RandomState(0)
    return Normalizer.fit(rs.rand(100, 30) * 512), Normalizer.fit(rs.rand(100, 2) * 512)


def test_precision_is_a_validated_sampling_setting_that_survives_the_checkpoint_dict():
    assert DiffusionConfig().precision == "fp32"  # the trained arithmetic unless asked
    d = with_sampling(DiffusionConfig(), precision="bf16")
    assert d.precision == "bf16" and with_sampling(d).precision == "bf16"
    with pytest.raises(ConfigError, match=r"diffusion.precision = 'fp16': expected one of fp32, bf16"):
        with_sampling(DiffusionConfig(), precision="fp16")
    cfg = PolicyConfig(diffusion=d)
    assert policy_config_from_dict(to_dict(cfg)).diffusion.precision == "bf16"
    old = to_dict(PolicyConfig())
    del old["diffusion"]["precision"]  # a checkpoint written before the field existed
    assert policy_config_from_dict(old).diffusion.precision == "fp32"


def test_bf16_wraps_the_network_and_fp32_leaves_it_alone():
    net = torch.nn.Linear(4, 3).eval()
    assert at_precision(net, "fp32") is net
    wrapped = at_precision(net, "bf16")
    assert isinstance(wrapped, Bf16Autocast) and not wrapped.training
    x = torch.randn(5, 4)
    with torch.no_grad():
        out, ref = wrapped(x), net(x)
    assert out.dtype == torch.float32
    assert not torch.equal(out, ref)  # computed in bfloat16 ...
    assert float((out - ref).norm() / ref.norm()) < 0.02  # ... to about bfloat16's 3 significant digits
    with pytest.raises(ValueError, match="expected one of fp32, bf16"):
        at_precision(net, "int8")


def test_a_bf16_plan_is_near_the_fp32_plan_and_the_traced_copy_matches_eager(norms, monkeypatch):
    monkeypatch.setattr(runtime, "native_bf16", lambda: True)  # the wrapper runs on any CPU, if slowly
    fp32, bf16 = _model("fp32"), _model("bf16")
    bf16.load_state_dict(fp32.state_dict())
    obs = torch.as_tensor(np.random.RandomState(1).rand(1, 2, 30) * 300 + 100, dtype=torch.float32)
    out32 = fp32.plan(norms[0].normalize(obs).repeat(3, 1, 1), torch.Generator().manual_seed(2), num_steps=3)
    out16 = bf16.plan(norms[0].normalize(obs).repeat(3, 1, 1), torch.Generator().manual_seed(2), num_steps=3)
    s32, s16 = out32["states"], out16["states"]
    assert not torch.equal(s32, s16)
    err = (s32 - s16).abs()  # normalised units ([-1, 1] spans the data)
    assert float(err.mean()) < 0.01 and float(err.max()) < 0.1
    traced = DiffusionPolicy(bf16, *norms, num_steps=3)
    eager = DiffusionPolicy(bf16, *norms, num_steps=3, trace=False)
    assert traced.cfg.diffusion.precision == "bf16"
    window = obs[0].numpy()
    traced.reset(4)
    eager.reset(4)
    assert np.allclose(traced.plan(window), eager.plan(window), atol=1e-3)


def test_a_cpu_without_native_bf16_plans_in_fp32_and_says_so(norms, monkeypatch, capsys):
    monkeypatch.setattr(runtime, "native_bf16", lambda: False)
    pol = DiffusionPolicy(_model("bf16"), *norms, num_steps=2)
    assert pol.cfg.diffusion.precision == "fp32" and pol.model.cfg.diffusion.precision == "fp32"
    err = capsys.readouterr().err
    assert "diffusion.precision bf16" in err and "planning in fp32" in err
    ref = DiffusionPolicy(_model("fp32"), *norms, num_steps=2)
    window = np.full((2, 30), 200.0)
    pol.reset(5)
    ref.reset(5)
    assert np.array_equal(pol.plan(window), ref.plan(window))  # exactly the fp32 policy


def test_native_bf16_answers_a_bool():
    assert native_bf16() in (True, False)
    cfg = dataclasses.replace(DiffusionConfig(), precision="bf16")
    cfg.validate()
