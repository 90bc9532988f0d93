"""Training on a device: the whole optimiser step runs there, the data and its random stream stay
on the CPU, and checkpoints come back as CPU tensors. Torch's shape-only ``meta`` device stands
in for a GPU: an op that mixes it with a CPU tensor raises, as a CUDA one would."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from policy.diffusion.checkpoint import load_checkpoint
from policy.diffusion.config import PolicyConfig, TrainConfig, with_overrides
from policy.diffusion.dataset import load_demonstrations
from policy.diffusion.trainer import Trainer, device_label, resolve_device, train
from s2r.cli import main as cli_main
from s2r.core.errors import ConfigError

from test_policy_train import FAST, TINY, write_demos  # noqa: E402

META = torch.device("meta")
CASES = [
    ("ours", TINY),
    ("dp", TINY),
    ("ours", {**TINY, "frame": "block", "goal_condition": True}),
    ("ours-no-inv", {**TINY, "relative_states": True, "diffusion.input_perturbation": 0.1}),
]


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return load_demonstrations(write_demos(tmp_path_factory.mktemp("dev") / "demos.hdf5", episodes=2, T=25))


def _trainer(demos, variant, over, out, device=META) -> Trainer:
    pcfg = with_overrides(PolicyConfig(variant=variant), over)
    return Trainer(demos, pcfg, replace(TrainConfig(), batch_size=8, **FAST), out, device=device)


@pytest.mark.parametrize("variant,over", CASES, ids=["ours", "dp", "ours-block-goal", "no-inv-relative-perturbed"])
def test_an_optimiser_step_runs_wholly_on_the_trainers_device(demos, tmp_path, variant, over):
    tr = _trainer(demos, variant, over, tmp_path)
    batch = tr.draw_batch()
    assert all(v.device.type == "cpu" for v in batch.values() if isinstance(v, torch.Tensor))
    terms = tr.optimise(batch)
    assert {v.device for v in terms.values()} == {META}
    assert {p.device for p in tr.model.parameters()} == {META} == {p.device for p in tr.ema.model.parameters()}
    state = [v for s in tr.opt.state.values() for v in s.values() if isinstance(v, torch.Tensor) and v.dim()]
    assert state and {v.device for v in state} == {META}  # AdamW's moments were made beside their parameters
    assert tr.ema.num_updates == 1


def test_a_cpu_tensor_inside_the_loss_is_caught(demos, tmp_path, monkeypatch):
    """The check can fail: the known-steps mask made on the CPU (as it was) breaks the step."""
    tr = _trainer(demos, "ours", TINY, tmp_path)
    made = tr.model._known_mask
    monkeypatch.setattr(tr.model, "_known_mask", lambda batch, device=None: made(batch))
    with pytest.raises((RuntimeError, NotImplementedError)):
        tr.optimise(tr.draw_batch())


def test_the_batches_do_not_depend_on_the_device(demos, tmp_path):
    a = _trainer(demos, "ours", TINY, tmp_path / "a", device="cpu").draw_batch()
    b = _trainer(demos, "ours", TINY, tmp_path / "b").draw_batch()
    for k, v in a.items():
        assert (v is None and b[k] is None) or torch.equal(v, b[k]), k


def test_devices_are_checked_by_name():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ConfigError, match=r"device 'gpu': expected cpu, cuda, cuda:N or auto"):
        resolve_device("gpu")
    with pytest.raises(ConfigError, match=r"device 'meta': expected cpu, cuda, cuda:N or auto"):
        resolve_device("meta")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match=r"device 'cuda': torch .* sees no CUDA GPU here"):
            resolve_device("cuda")
    assert device_label(torch.device("cpu")) == "cpu"


def test_a_checkpoint_records_its_device_and_holds_cpu_tensors(tmp_path):
    data = write_demos(tmp_path / "demos.hdf5", episodes=2, T=25)
    train(data, "ours", tmp_path / "run", steps=3, batch_size=8, policy_overrides=TINY, train_overrides=FAST,
          evaluator=None, progress=False, device="cpu")
    ck = load_checkpoint(tmp_path / "run" / "last.pt")
    assert ck["device"] == "cpu"
    tensors = [v for k in ("model", "optimizer") for v in _leaves(ck[k])] + list(_leaves(ck["ema"]))
    assert tensors and all(t.device.type == "cpu" for t in tensors)


def _leaves(obj):
    if isinstance(obj, torch.Tensor):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _leaves(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _leaves(v)


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without a CUDA GPU")
def test_the_command_refuses_a_missing_gpu_before_reading_anything(tmp_path, capsys):
    rc = cli_main(["policy", "train", "--data", str(tmp_path / "none.hdf5"), "--variant", "ours",
                   "--out", str(tmp_path / "run"), "--device", "cuda"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "device 'cuda': torch" in err and "sees no CUDA GPU here" in err
    assert not (tmp_path / "run").exists()
