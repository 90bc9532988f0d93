"""The prepared device call (scripts/device_capacity.sh) runs its whole path on the CPU on tiny
settings: a probe, the resumed run sized to the probe's speed, the open-loop judgement, and an
EMA-only checkpoint that plans."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from policy.diffusion.checkpoint import load_checkpoint
from policy.diffusion.runtime import load_policy_from_checkpoint

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "device_capacity.sh"
DEMOS = ROOT / "fixtures/demos/pushl_expert_plan_starts_1223_15.hdf5"
TINY = {"PY": sys.executable, "DEVICE": "cpu", "DIMS": "8,16", "BATCH": "8", "PROBE_MINUTES": "0.02",
        "MINUTES": "0.05", "THREADS": "1", "EPISODES": "1", "BASELINE": "", "DATA": str(DEMOS)}


def _run(out: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SCRIPT)], cwd=ROOT, env={**os.environ, **TINY, "OUT": str(out), **env},
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def done(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("capacity")
    r = _run(out)
    assert r.returncode == 0, r.stderr[-2000:]
    return out


def test_the_run_is_sized_by_its_probe_and_resumed_not_restarted(done):
    summary = json.loads((done / "summary.json").read_text())
    log = [json.loads(x) for x in (done / "run" / "train_log.jsonl").read_text().splitlines()]
    steps = [r["step"] for r in log if "lr" in r]
    assert summary["steps"] == load_checkpoint(done / "run" / "last.pt")["step"] > 0
    # one run: the logged steps rise without a restart, and the schedule ends at the planned total
    assert steps == sorted(steps) and len(set(steps)) == len(steps) and steps[-1] == summary["steps"]
    # sized from the probe's speed: about MINUTES of training (generous bounds on a shared CPU)
    assert 0.02 < summary["train_minutes"] < 0.05 * 1.3 + 0.5
    assert summary["device"] == "cpu" and summary["down_dims"] == [8, 16] and summary["batch"] == 8


def test_it_judges_the_plans_and_keeps_an_ema_checkpoint_that_plans(done):
    summary = json.loads((done / "summary.json").read_text())
    ol = json.loads((done / "open_loop.json").read_text())
    assert ol["sample"] == {"sampler": "dpmpp2m", "num_steps": 6, "temperature": 0.75}
    assert list(summary["first_action_median"].values()) == [ol["policies"][0]["actions"]["median"][0]]
    assert summary["ema_kept"] and summary["ema_dtype"] == "float32"
    assert (done / "run" / "ema.pt").stat().st_size == summary["ema_bytes"]
    pol = load_policy_from_checkpoint(done / "run" / "ema.pt")
    full = load_policy_from_checkpoint(done / "run" / "last.pt")
    for a, b in zip(pol.model.state_dict().values(), full.model.state_dict().values()):
        assert torch.equal(a, b)  # the EMA weights, as in last.pt
    obs = np.tile(np.linspace(150, 350, 30), (2, 1))
    assert np.isfinite(pol.plan(obs)).all()


def test_bad_settings_are_refused_before_any_work(tmp_path, done):
    r = _run(tmp_path / "a", DATA=str(tmp_path / "none.hdf5"))
    assert r.returncode == 2 and "training file" in r.stderr and "none.hdf5 not found" in r.stderr
    r = _run(tmp_path / "b", MINUTES="-1")
    assert r.returncode == 2 and "MINUTES=-1: expected a number of minutes > 0" in r.stderr
    r = _run(done)
    assert r.returncode == 2 and "run/last.pt exists: choose an empty OUT" in r.stderr
    assert not (tmp_path / "a" / "run").exists() and not (tmp_path / "b" / "run").exists()


def test_an_ema_too_big_for_a_device_call_comes_back_in_float16(tmp_path):
    r = _run(tmp_path, EMA_LIMIT_BYTES="500000")  # the tiny network's float32 EMA file is ~0.7 MB
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["ema_dtype"] == "float16" and summary["ema_kept"] and summary["ema_bytes"] < 500000
    half = load_policy_from_checkpoint(tmp_path / "run" / "ema.pt")
    full = load_policy_from_checkpoint(tmp_path / "run" / "last.pt")
    assert all(p.dtype == torch.float32 for p in half.model.parameters())  # cast back on loading
    for a, b in zip(half.model.state_dict().values(), full.model.state_dict().values()):
        if b.is_floating_point():
            assert torch.allclose(a, b, rtol=2e-3, atol=1e-4)
