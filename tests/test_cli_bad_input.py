"""Every bad value is answered in one line; nothing is written; Ctrl-C leaves nothing half-written.

The table runs the real entry point (``s2r.cli.main(argv)`` in-process) with the working
folder set to an empty ``tmp_path``. Each case must exit with status 2, print exactly one
``s2r: error:`` line (naming what is wrong), no traceback, and leave the working folder and
the input files unchanged. The SIGINT cases run ``python -m s2r.cli`` in a subprocess.
Property tests (Hypothesis): no target, NaN and inf included, ever yields a command outside
the safety envelope; no limit that is not finite and positive is accepted; the argument
types accept exactly the valid values.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from s2r.cli import main

ROOT = Path(__file__).resolve().parent.parent
RIG = str(ROOT / "fixtures" / "rig_synthetic.yaml")


# --- input files (built once, outside the working folder) -------------------------------
def _write_demos(path: Path, nan_action: bool = False, kp_width: int = 28) -> str:
    import h5py

    rs = np.random.RandomState(0)
    with h5py.File(path, "w") as f:
        for i in range(2):
            g = f.create_group(f"data/demo_{i}")
            T = 30
            g["obs/keypoints"] = rs.uniform(100, 400, (T, kp_width)).astype(np.float32)
            g["obs/agent_pos"] = rs.uniform(100, 400, (T, 2)).astype(np.float32)
            a = rs.uniform(100, 400, (T, 2)).astype(np.float32)
            if nan_action and i == 1:
                a[7, 0] = np.nan
            g["actions"] = a
    return str(path)


def _tiny_rig(path: Path, **robot) -> dict:
    K = [[50.0, 0, 32.0], [0, 50.0, 24.0], [0, 0, 1]]
    T = [[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 0.8], [0, 0, 0, 1]]
    doc = {"format": "s2r.rig", "version": 1,
           "cameras": {"cam0": {"width": 64, "height": 48, "K": K, "dist": [0] * 5, "depth_scale": 0.001,
                                "T_world_cam": T}},
           "robot": {"tcp_offset_m": 0.12, **robot}}
    path.write_text(yaml.safe_dump(doc))
    return doc


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, str]:
    import h5py
    import torch

    from s2r.recording import RecordingWriter
    from transforms.rig import load_rig

    d = tmp_path_factory.mktemp("inputs")
    f: dict[str, str] = {"dir": str(d)}
    f["demos"] = _write_demos(d / "demos.hdf5")
    f["demos_nan"] = _write_demos(d / "demos_nan.hdf5", nan_action=True)
    f["demos_kp27"] = _write_demos(d / "demos_kp27.hdf5", kp_width=27)
    ck = torch.load(ROOT / "fixtures" / "policy" / "dp.pt", map_location="cpu", weights_only=True)
    ck.pop("ema")
    torch.save(ck, d / "no_ema.pt")
    f["no_ema"] = str(d / "no_ema.pt")
    f["ckpt"] = str(ROOT / "fixtures" / "policy" / "dp.pt")
    # a one-camera rig and recordings of it
    _tiny_rig(d / "rig.yaml")
    f["rig"] = str(d / "rig.yaml")
    rig = load_rig(d / "rig.yaml")
    for name in ("rec", "rec_nan"):
        with RecordingWriter(d / f"{name}.h5", rig.cameras) as w:
            for i in range(3):
                w.append({"cam0": np.zeros((48, 64, 3), np.uint8)}, {"cam0": np.full((48, 64), 800, np.uint16)}, 0.1 * i)
        f[name] = str(d / f"{name}.h5")
    with h5py.File(f["rec_nan"], "a") as h:
        h["cameras/cam0/stamp"][1] = np.nan
    # bad rigs
    doc = _tiny_rig(d / "rig_tcp.yaml", tcp_offset_m=-0.1)
    f["rig_tcp"] = str(d / "rig_tcp.yaml")
    doc["robot"]["tcp_offset_m"] = 0.12
    doc["sim_mapping"] = {"push_height": float("nan")}
    (d / "rig_push.yaml").write_text(yaml.safe_dump(doc))
    f["rig_push"] = str(d / "rig_push.yaml")
    doc["sim_mapping"] = {"scale": -0.001}
    (d / "rig_scale.yaml").write_text(yaml.safe_dump(doc))
    f["rig_scale"] = str(d / "rig_scale.yaml")
    doc["sim_mapping"] = {}
    doc["cameras"]["cam0"]["T_world_cam"] = [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, -1.0, 0.8], [0, 0, 0, 1]]
    (d / "rig_reflect.yaml").write_text(yaml.safe_dump(doc))
    f["rig_reflect"] = str(d / "rig_reflect.yaml")
    (d / "bad.yaml").write_text("format: s2r.rig\ncameras: [a, b\n  c: {\n")
    f["bad_yaml"] = str(d / "bad.yaml")
    (d / "notes.txt").write_text("just some words, not a calibration\n")
    f["text"] = str(d / "notes.txt")
    # camera files
    ros = {"image_width": 640, "image_height": 480, "camera_name": "cam0",
           "camera_matrix": {"rows": 3, "cols": 3, "data": [float("nan"), 0, 320, 0, 600, 240, 0, 0, 1]},
           "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0] * 5}}
    (d / "ros_nan.yaml").write_text(yaml.safe_dump(ros))
    f["ros_nan"] = str(d / "ros_nan.yaml")
    ros["camera_matrix"]["data"][0] = 600.0
    ros["image_width"] = "wide"
    (d / "ros_width.yaml").write_text(yaml.safe_dump(ros))
    f["ros_width"] = str(d / "ros_width.yaml")
    # JSON lists
    for name, obj in (("empty", []), ("init_bad", [["a", 1, 2, 3, 4, 5, 6, 7]]), ("init_ragged", [[1, 2, 3], [4]]),
                      ("actions_ragged", [[1, 2], [3]]), ("actions_str", [["u", "v"]])):
        (d / f"{name}.json").write_text(json.dumps(obj))
        f[name] = str(d / f"{name}.json")
    (d / "captures").mkdir()
    (d / "movie.mp4").mkdir()
    f["captures"] = str(d / "captures")
    return f


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for p in sorted(folder.rglob("*")):
        st_ = p.lstat()
        out[str(p.relative_to(folder))] = (st_.st_size, st_.st_mtime_ns)
    return out


def _ik_benchmark(argv: list[str]) -> int:
    from benchmark_module import load_benchmark

    return load_benchmark("ik", "bench_ik").main(argv)


# (id, argv with {name} for input files, text the error line must contain)
CASES = [
    # safety limits and seeds
    ("tip-speed-nan", ["run", "--max-tip-speed", "nan"], "--max-tip-speed must be a finite number > 0"),
    ("tip-speed-inf", ["run", "--max-tip-speed", "inf"], "--max-tip-speed"),
    ("tip-speed-neg", ["run", "--max-tip-speed", "-1"], "--max-tip-speed"),
    ("run-seed-neg", ["run", "--seed", "-1"], "--seed must be in [0, 4294967295]"),
    ("run-seed-huge", ["run", "--seed", "4294967296"], "--seed must be in [0, 4294967295]"),
    ("run-seed-text", ["run", "--seed", "abc"], "--seed must be a seed"),
    ("run-seed-overflow", ["run", "--seed", "4294967295", "--episodes", "2"], "passes the largest seed"),
    ("run-max-steps", ["run", "--max-steps", "0"], "--max-steps must be at least 1, got 0"),
    ("run-episodes", ["run", "--episodes", "-3"], "--episodes must be at least 1"),
    ("run-init-empty", ["run", "--init-states", "{empty}"], "the list is empty"),
    ("run-rrd-dir", ["run", "--rrd", "{dir}"], "--rrd must be a .rrd"),
    ("run-rrd-unwritable", ["run", "--rrd", "/proc/run.rrd"], "not writable"),
    ("run-perturb-kind", ["run", "--perturb", "jiggle@3"], "--perturb: 'jiggle@3': unknown kind 'jiggle'"),
    ("run-perturb-no-trigger", ["run", "--perturb", "along"], "expected KIND@STEP"),
    ("run-perturb-step-0", ["run", "--perturb", "far@0"], "the trigger step must be an integer >= 1"),
    ("run-perturb-score", ["run", "--perturb", "far@r1"], "the score trigger must be in (0, 1)"),
    ("run-perturb-mm-0", ["run", "--perturb", "separate@3:mm=0"], "separate: mm must be in (0, 300]"),
    ("run-perturb-deg", ["run", "--perturb", "along@3:deg=720"], "deg must be in [-180, 180]"),
    ("run-perturb-key", ["run", "--perturb", "squeeze@3:block=L0"], "squeeze takes deg, mm, not block"),
    ("run-perturb-block", ["run", "--perturb", "far@3:block=L7"], "block must be one of L0, L1"),
    ("run-perturb-late", ["run", "--perturb", "far@500"], "step 500 is not before the last step (500)"),
    ("run-perturb-late-playback", ["run", "--scene", "playback", "--max-steps", "5", "--perturb", "separate@9"],
     "step 9 is not before the last step (5)"),
    ("run-perturb-outside", ["run", "--perturb", "far@3:x=900,y=0"], "(900, 0) mm is outside the arena"),
    ("render-seed", ["pushl", "render", "--seed", "-1", "--out", "v.mp4"], "--seed must be in [0, 4294967295]"),
    ("render-size-0", ["pushl", "render", "--seed", "1", "--size", "0", "--out", "v.mp4"], "--size must be in [16, 4096]"),
    ("render-gif", ["pushl", "render", "--seed", "1", "--out", "v.gif"], "must be a .mp4 video"),
    ("render-out-dir", ["pushl", "render", "--seed", "1", "--out", "{dir}/movie.mp4"], "is a folder"),
    ("pushl-eval-seeds", ["pushl", "eval", "--seeds", "-5"], "--seeds '-5'"),
    ("pushl-eval-seeds-huge", ["pushl", "eval", "--seeds", "4294967290-4294967299"], "seeds in [0, 4294967295]"),
    ("pushl-eval-episodes", ["pushl", "eval", "--episodes", "0"], "--episodes must be at least 1"),
    ("pushl-eval-expert-field", ["pushl", "eval", "--policy", "expert:place_slak=2"],
     "'place_slak' is not a numeric field of expert's config"),
    ("pushl-eval-expert-value", ["pushl", "eval", "--policy", "expert:place_slack=nan"],
     "place_slack='nan': expected a finite number"),
    ("pushl-demos-expert-legacy-option", ["pushl", "demos", "--episodes", "1", "--out", "d.hdf5",
                                          "--expert", "expert-legacy:backoff=3"], "takes no FIELD=VALUE options"),
    ("pushl-demos-expert-smoothed-samples", ["pushl", "demos", "--episodes", "1", "--out", "d.hdf5",
                                             "--expert", "expert-smoothed:samples=-2"], "samples must be >= 0"),
    ("pushl-eval-replan-0", ["pushl", "eval", "--replan-every", "0"], "--replan-every must be at least 1"),
    ("pushl-eval-replan-nan", ["pushl", "eval", "--replan-every", "nan"], "--replan-every"),
    ("pushl-eval-replan-ckpt", ["pushl", "eval", "--policy", "fixtures/policy/ours.pt", "--replan-every", "4"],
     "--replan-every applies to the scripted experts"),
    ("pushl-eval-unknown-policy", ["pushl", "eval", "--policy", "oracle"], "unknown policy 'oracle'"),
    ("demos-expert-unknown", ["pushl", "demos", "--episodes", "1", "--out", "d.hdf5", "--expert", "oracle"], "--expert"),
    ("pushl-eval-init-empty", ["pushl", "eval", "--init-states", "{empty}"], "--init-states"),
    ("pushl-eval-init-bad", ["pushl", "eval", "--init-states", "{init_bad}"], "entry 0 must be"),
    ("pushl-eval-init-ragged", ["pushl", "eval", "--init-states", "{init_ragged}"], "entry 0 must be"),
    ("replay-actions-ragged", ["pushl", "replay", "--init-state", "100,100,0,400,400,0,250,250", "--actions",
                               "{actions_ragged}"], "list of [u, v] pairs"),
    ("replay-actions-str", ["pushl", "replay", "--init-state", "100,100,0,400,400,0,250,250", "--actions",
                            "{actions_str}"], "list of [u, v] pairs"),
    ("replay-actions-empty", ["pushl", "replay", "--init-state", "100,100,0,400,400,0,250,250", "--actions",
                              "{empty}"], "non-empty"),
    ("replay-state-nan", ["pushl", "replay", "--init-state", "nan,100,0,400,400,0,250,250", "--actions",
                          "{actions_ragged}"], "8 comma-separated"),
    ("demos-seed", ["pushl", "demos", "--episodes", "1", "--out", "d.hdf5", "--seed-start", "-1"], "--seed-start"),
    ("demos-episodes", ["pushl", "demos", "--episodes", "0", "--out", "d.hdf5"], "--episodes must be at least 1"),
    ("demos-workers", ["pushl", "demos", "--episodes", "1", "--out", "d.hdf5", "--workers", "0"], "--workers"),
    ("demos-starts-unknown", ["pushl", "demos", "--episodes", "1", "--out", "d.hdf5", "--starts", "tilted"],
     "--starts"),
    ("demos-starts-wall-seed", ["pushl", "demos", "--episodes", "1", "--out", "d.hdf5", "--seed-start", "10",
                                "--starts", "independent-angles"], "--starts independent-angles needs seeds > 50"),
    ("demos-max-steps-1", ["pushl", "demos", "--episodes", "1", "--max-steps", "1", "--workers", "1", "--out", "d.hdf5"],
     "solved none of 100 episodes"),
    ("synth-record-seed", ["synth", "record", "--out", "r.h5", "--seed", "-1"], "--seed must be in"),
    ("synth-record-fps", ["synth", "record", "--out", "r.h5", "--fps", "0"], "--fps must be"),
    ("synth-record-frames", ["synth", "record", "--out", "r.h5", "--frames", "0"], "--frames must be at least 1"),
    ("synth-record-motion", ["synth", "record", "--out", "r.h5", "--motion-mm", "-1"], "--motion-mm"),
    ("synth-record-out", ["synth", "record", "--out", "/proc/r.h5"], "not writable"),
    ("synth-calib-seed", ["synth", "calib", "--out", "c", "--seed", "99999999999"], "--seed must be in"),
    ("synth-calib-views", ["synth", "calib", "--out", "c", "--views", "0"], "--views"),
    ("synth-calib-out-file", ["synth", "calib", "--out", "{text}"], "not a folder"),
    ("synth-calib-out-foreign", ["synth", "calib", "--out", "{captures}/..", "--views", "1"], "not an `s2r synth calib`"),
    ("synth-rig-out", ["synth", "rig", "--out", "{dir}"], "is a folder"),
    ("record-seed", ["record", "--out", "r.h5", "--seed", "-1"], "--seed must be in"),
    ("record-seed-huge", ["record", "--out", "r.h5", "--seed", "4294967296"], "--seed must be in"),
    ("record-fps", ["record", "--out", "r.h5", "--fps", "nan"], "--fps must be"),
    ("record-out-is-input", ["record", "--source", "playback", "--input", "{rec}", "--out", "{rec}"],
     "is the --input recording itself"),
    # robot
    ("tcp-nan", ["robot", "fk", "--q", "0,0,0,0,0,0", "--tcp-offset", "nan"], "--tcp-offset must be"),
    ("tcp-neg", ["robot", "ik", "--target", "0.3,0,0.1", "--tcp-offset", "-1"], "--tcp-offset must be"),
    ("tcp-huge", ["robot", "urdf", "--out", "u.urdf", "--tcp-offset", "5"], "--tcp-offset must be a finite number in (0, 0.5]"),
    ("fk-short", ["robot", "fk", "--q", "1,2"], "expected 6 comma-separated numbers"),
    ("fk-nan", ["robot", "fk", "--q", "0", "0", "0", "0", "0", "nan"], "no NaN or inf"),
    ("fk-text", ["robot", "fk", "--q", "a,b,c,d,e,f"], "--q"),
    ("ik-four", ["robot", "ik", "--target", "-0.2", "-0.2", "0.015", "1"], "expected 3 comma-separated numbers"),
    ("ik-missing-value", ["robot", "ik", "--target"], "--target"),
    ("urdf-out-dir", ["robot", "urdf", "--out", "."], "is a folder"),
    ("urdf-out-proc", ["robot", "urdf", "--out", "/proc/u.urdf"], "not writable"),
    # policy
    ("train-batch-0", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--batch", "0"],
     "--batch must be at least 1"),
    ("train-steps-0", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--steps", "0"],
     "--steps must be at least 1"),
    ("train-lr-nan", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--lr", "nan"], "--lr"),
    ("train-lr-neg", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--lr", "-1"], "--lr"),
    ("train-seed", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--seed", "-2"], "--seed"),
    ("train-device-name", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--device", "gpu"],
     "device 'gpu': expected cpu, cuda, cuda:N or auto"),
    ("train-device-meta", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--device", "meta"],
     "device 'meta': expected cpu, cuda, cuda:N or auto"),
    ("train-device-index", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--device", "cuda:-1"],
     "device 'cuda:-1'"),
    ("train-extra-demos-missing", ["policy", "train", "--data", "{demos}", "--variant", "ours", "--out", "run",
                                   "--extra-demos", "missing.hdf5"], "missing.hdf5"),
    ("train-extra-demos-not-hdf5", ["policy", "train", "--data", "{demos}", "--variant", "ours", "--out", "run",
                                    "--extra-demos", "{text}"], "not a readable HDF5 file"),
    ("train-down-dims", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--down-dims", "a,b"],
     "--down-dims"),
    ("train-cond-encoder-0", ["policy", "train", "--data", "{demos}", "--variant", "ours", "--out", "run",
                              "--cond-encoder", "64,0"], "--cond-encoder"),
    ("train-prediction-type", ["policy", "train", "--data", "{demos}", "--variant", "ours", "--out", "run",
                               "--prediction-type", "x0"], "--prediction-type"),
    ("train-inverse-history-0", ["policy", "train", "--data", "{demos}", "--variant", "ours", "--out", "run",
                                 "--inverse-history", "0"], "--inverse-history"),
    ("train-timestep-sampler", ["policy", "train", "--data", "{demos}", "--variant", "ours", "--out", "run",
                                "--timestep-sampler", "ddim"], "--timestep-sampler"),
    ("train-horizon-1", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--horizon", "1"],
     "--horizon"),
    ("train-frame", ["policy", "train", "--data", "{demos}", "--variant", "ours", "--out", "run", "--frame", "table"],
     "--frame"),
    ("train-goal-world", ["policy", "train", "--data", "{demos}", "--variant", "ours", "--out", "run",
                          "--goal-condition"], "goal_condition needs frame = 'block'"),
    ("train-out-file", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "{text}"], "not a folder"),
    ("train-nan-demos", ["policy", "train", "--data", "{demos_nan}", "--variant", "dp", "--out", "run"],
     "demo_1/actions holds NaN or inf"),
    ("train-kp-width", ["policy", "train", "--data", "{demos_kp27}", "--variant", "dp", "--out", "run"],
     "keypoints has width 27, expected 28"),
    ("train-resume-nothing", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--resume"],
     "last.pt does not exist"),
    ("eval-no-ema", ["policy", "eval", "--checkpoint", "{no_ema}"], "missing key 'ema'"),
    ("export-no-ema", ["policy", "export", "--checkpoint", "{no_ema}", "--out", "slim.pt"], "missing key 'ema'"),
    ("export-out-dir", ["policy", "export", "--checkpoint", "{no_ema}", "--out", "{dir}"], "--out"),
    ("export-candidates-dp", ["policy", "export", "--checkpoint", "{ckpt}", "--out", "slim.pt", "--candidates", "8"],
     "variant dp predicts actions only"),
    ("export-temperature-nan", ["policy", "export", "--checkpoint", "{ckpt}", "--out", "slim.pt", "--temperature",
                                "nan"], "--temperature"),
    ("eval-episodes", ["policy", "eval", "--episodes", "0"], "--episodes must be at least 1"),
    ("eval-default-checkpoint", ["policy", "eval", "--action-steps", "99"], "action steps 99"),
    ("eval-temperature", ["policy", "eval", "--temperature", "nan"], "--temperature"),
    ("collect-test-seeds", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "99990-100010", "--out", "c.hdf5"],
     "test seed(s) (100000-100010)"),
    ("collect-seeds-text", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "a-b", "--out", "c.hdf5"],
     "--seeds must be A-B"),
    ("collect-seeds-reversed", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "9-3", "--out", "c.hdf5"],
     "--seeds must be A-B"),
    ("collect-no-checkpoint", ["policy", "collect", "--checkpoint", "nope.pt", "--seeds", "6000", "--out", "c.hdf5"],
     "no such file"),
    ("collect-out-proc", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "6000", "--out", "/proc/c.hdf5"],
     "not writable"),
    ("collect-out-suffix", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "6000", "--out", "c.txt"],
     "must be a .hdf5 or .h5 file"),
    ("collect-out-is-ckpt", ["policy", "collect", "--checkpoint", "{demos}", "--seeds", "6000", "--out", "{demos}"],
     "is the --checkpoint itself"),
    ("collect-starts-unknown", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "6000", "--out", "c.hdf5",
                                "--starts", "tilted"], "--starts"),
    ("collect-starts-wall-seed", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "10-60", "--out",
                                  "c.hdf5", "--starts", "independent-angles"],
     "--starts independent-angles needs seeds > 50"),
    ("collect-workers-0", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "6000", "--out", "c.hdf5",
                           "--workers", "0"], "--workers must be at least 1"),
    ("collect-perturb-gap-one", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "6000", "--out", "c.hdf5",
                                 "--actor", "perturbed-expert", "--perturb-gap", "5"], "--perturb-gap 5: expected two"),
    ("collect-perturb-gap-reversed", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "6000", "--out",
                                      "c.hdf5", "--actor", "perturbed-expert", "--perturb-gap", "9,3"],
     "perturbation gap = 9,3"),
    ("collect-perturb-hold-nan", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "6000", "--out", "c.hdf5",
                                  "--actor", "perturbed-expert", "--perturb-hold", "nan"], "--perturb-hold"),
    ("collect-perturb-offset-negative", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "6000", "--out",
                                         "c.hdf5", "--actor", "perturbed-expert", "--perturb-offset", "-5,10"],
     "perturbation offset = -5.0,10.0"),
    ("collect-actor-unknown", ["policy", "collect", "--checkpoint", "{ckpt}", "--seeds", "6000", "--out", "c.hdf5",
                               "--actor", "noisy"], "invalid choice: 'noisy'"),
    ("train-windows-plan-starts-old-file", ["policy", "train", "--data", "{demos}", "--variant", "ours", "--out", "run",
                                            "--windows", "plan-starts"], "no plan_start"),
    ("train-extra-is-demos", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run",
                              "--extra-data", "{demos}"], "pass it as --data"),
    ("train-extra-missing", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run",
                             "--extra-data", "nope.hdf5"], "collected windows nope.hdf5: no such file"),
    ("train-init-and-resume", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run",
                               "--init", "{ckpt}", "--resume"], "give one of them"),
    ("train-init-missing", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run",
                            "--init", "nope.pt"], "no such file"),
    ("train-init-variant", ["policy", "train", "--data", "{demos}", "--variant", "ours", "--out", "run",
                            "--init", "{ckpt}"], "trained variant 'dp', --variant says 'ours'"),
    ("eval-eta-range", ["policy", "eval", "--eta", "1.5"], "--eta"),
    ("eval-eta-ddpm", ["policy", "eval", "--sampler", "ddpm", "--eta", "0.5"], "applies to the ddim sampler only"),
    ("eval-eta-dpmpp2m", ["policy", "eval", "--sampler", "dpmpp2m", "--eta", "0.5"], "applies to the ddim sampler only"),
    ("eval-sampler-unknown", ["policy", "eval", "--sampler", "heun"], "--sampler"),
    ("eval-inference-steps-0", ["policy", "eval", "--inference-steps", "0"], "--inference-steps"),
    ("eval-candidates-0", ["policy", "eval", "--candidates", "0"], "--candidates must be in [1, 256], got 0"),
    ("eval-candidates-nan", ["policy", "eval", "--candidates", "nan"], "--candidates must be a number of plans"),
    ("eval-candidates-kept-neg", ["policy", "eval", "--candidates-kept", "-1"],
     "--candidates-kept must be in [0, 256], got -1"),
    ("eval-cut-after-0", ["policy", "eval", "--cut-after", "0"], "--cut-after"),
    ("eval-precision-fp16", ["policy", "eval", "--precision", "fp16"], "--precision"),
    ("export-precision-empty", ["policy", "export", "--checkpoint", "{ckpt}", "--out", "x.pt", "--precision", ""],
     "--precision"),
    ("eval-candidates-dp", ["policy", "eval", "--checkpoint", "{ckpt}", "--candidates", "4"],
     "variant dp predicts actions only"),
    ("train-candidates-dp", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run",
                             "--candidates", "4"], "variant dp predicts actions only"),
    ("train-adam-betas", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--adam-betas",
                          "0.9,1.0"], "--adam-betas"),
    ("train-adam-betas-one", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run",
                              "--adam-betas", "0.9"], "--adam-betas"),
    ("train-extra-fraction-1", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run",
                                "--extra-fraction", "1"], "--extra-fraction must be a finite number in [0, 1), got 1"),
    ("train-extra-fraction-nan", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run",
                                  "--extra-fraction", "nan"], "--extra-fraction"),
    ("train-input-perturbation-nan", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run",
                                      "--input-perturbation", "nan"], "--input-perturbation"),
    ("train-ema-max-decay-1", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run",
                               "--ema-max-decay", "1"], "--ema-max-decay"),
    ("train-ema-power-neg", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run",
                             "--ema-power", "-0.75"], "--ema-power"),
    ("train-t0-term", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--t0-term", "clamp"],
     "--t0-term"),
    ("train-eta-ddpm", ["policy", "train", "--data", "{demos}", "--variant", "dp", "--out", "run", "--sampler", "ddpm",
                        "--eta", "0.5"], "--eta 0.5 applies to --sampler ddim only"),
    ("select-test-seeds", ["policy", "select", "--run", "run", "--seeds", "100000-100009"], "test seed(s) (100000-100009)"),
    ("select-no-run", ["policy", "select", "--run", "run", "--seeds", "5000-5019"], "--run run: not a folder"),
    ("select-empty-run", ["policy", "select", "--run", "{captures}", "--seeds", "5000"], "no ema_<step>.pt or last.pt"),
    ("select-seeds-text", ["policy", "select", "--run", "{captures}", "--seeds", "a-b"], "--seeds"),
    ("select-workers-0", ["policy", "select", "--run", "{captures}", "--seeds", "5000", "--workers", "0"], "--workers"),
    ("select-confirm-overlap", ["policy", "select", "--run", "run", "--seeds", "5000-5099", "--confirm-seeds", "5090-5199"],
     "--confirm-seeds share 10 seed(s) with --seeds (first 5090)"),
    ("select-confirm-test", ["policy", "select", "--run", "run", "--seeds", "5000", "--confirm-seeds", "100000-100049"],
     "test seed(s)"),
    ("select-against-alone", ["policy", "select", "--run", "run", "--seeds", "5000", "--against", "fixtures/policy/ours.pt"],
     "--against needs --confirm-seeds"),
    ("select-against-missing", ["policy", "select", "--run", "run", "--seeds", "5000", "--confirm-seeds", "5001",
                                "--against", "nope.pt"], "--against nope.pt: no such checkpoint file"),
    ("select-steps-text", ["policy", "select", "--run", "run", "--seeds", "5000", "--steps", "20k"], "--steps"),
    ("select-steps-neg", ["policy", "select", "--run", "run", "--seeds", "5000", "--steps", "20000,-2"], "--steps"),
    ("select-steps-empty", ["policy", "select", "--run", "run", "--seeds", "5000", "--steps", ""], "--steps"),
    ("select-confirm-text", ["policy", "select", "--run", "run", "--seeds", "5000", "--confirm-seeds", "a-b"],
     "--confirm-seeds"),
    # verify
    ("verify-tol-nan", ["verify", "rig", "--rig", "{rig}", "--recording", "{rec}", "--tol-mm", "nan"], "--tol-mm"),
    ("verify-tol-neg", ["verify", "rig", "--rig", "{rig}", "--recording", "{rec}", "--tol-mm", "-1"], "--tol-mm"),
    ("verify-frames-range", ["verify", "rig", "--rig", "{rig}", "--recording", "{rec}", "--frames", "0,7"],
     "--frames 7: out of range"),
    ("verify-frames-text", ["verify", "rig", "--rig", "{rig}", "--recording", "{rec}", "--frames", "a,b"], "--frames"),
    ("verify-tcp-neg", ["verify", "transforms", "--rig", "{rig_tcp}"], "robot.tcp_offset_m must be in (0, 0.5]"),
    ("verify-push-height-nan", ["verify", "transforms", "--rig", "{rig_push}"], "rig_push.yaml: sim_mapping.push_height"),
    ("verify-sim-scale", ["verify", "transforms", "--rig", "{rig_scale}"], "rig_scale.yaml: sim_mapping.scale"),
    ("verify-reflection", ["verify", "transforms", "--rig", "{rig_reflect}"], "not a rigid transform: its rotation"),
    ("verify-yaml-syntax", ["verify", "transforms", "--rig", "{bad_yaml}"], "not valid YAML"),
    ("verify-rig-folder", ["verify", "transforms", "--rig", "{dir}"], "is a folder; expected a YAML file"),
    # calibrate
    ("extrinsics-world-board-nan", ["calibrate", "extrinsics", "--captures", "{captures}", "--world-board=nan,0,0,0"],
     "--world-board"),
    ("extrinsics-world-board-short", ["calibrate", "extrinsics", "--captures", "{captures}", "--world-board", "-1,2"],
     "--world-board"),
    ("extrinsics-world-board-text", ["calibrate", "extrinsics", "--captures", "{captures}", "--world-board-file",
                                     "{text}"], "expected a YAML mapping with T_world_board"),
    ("extrinsics-out-dir", ["calibrate", "extrinsics", "--captures", "{captures}", "--out", "{dir}"], "is a folder"),
    ("import-nan-fx", ["calibrate", "import", "cam0={ros_nan}", "--out", "rig.yaml"], "contains NaN or inf"),
    ("import-width-text", ["calibrate", "import", "cam0={ros_width}", "--out", "rig.yaml"], "image_width"),
    ("import-opencv-text", ["calibrate", "import", "cam0={text}", "--format", "opencv", "--out", "rig.yaml"],
     "not an OpenCV FileStorage file"),
    ("import-out-proc", ["calibrate", "import", "cam0={ros_nan}", "--out", "/proc/rig.yaml"], "not writable"),
    ("intrinsics-reject-k", ["calibrate", "intrinsics", "--reject-k", "nan"], "--reject-k"),
    # estimate / colors
    ("estimate-nan-stamp", ["estimate", "{rec_nan}", "--rig", "{rig}", "--out", "p.h5"], "NaN or inf stamps"),
    ("estimate-out-dir", ["estimate", "{rec}", "--out", "{dir}"], "is a folder"),
    ("estimate-out-proc", ["estimate", "{rec}", "--out", "/proc/p.h5"], "not writable"),
    ("estimate-out-is-input", ["estimate", "{rec}", "--out", "{rec}"], "is the recording itself"),
    ("estimate-start", ["estimate", "{rec}", "--out", "p.h5", "--start", "-1"], "--start"),
    ("colors-coverage", ["colors", "--recording", "{rec}", "--coverage", "0"], "--coverage"),
    # benchmarks
    ("bench-ik-n0", ["@ik", "--n", "0"], "--n must be in [1, 1000000]"),
]


@pytest.mark.parametrize("case_id, argv, expect", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gives_one_line(case_id, argv, expect, inputs, tmp_path, monkeypatch, capsys):
    argv = [a.format(**inputs) for a in argv]
    monkeypatch.chdir(tmp_path)
    before_in = _snapshot(Path(inputs["dir"]))
    rc = _ik_benchmark(argv[1:]) if argv[0] == "@ik" else main(argv)
    cap = capsys.readouterr()
    err = cap.err
    assert rc == 2, (rc, err[-500:])
    assert err.count("s2r: error:") == 1, err[-800:]
    assert "Traceback" not in err and "Traceback" not in cap.out
    line = next(ln for ln in err.replace("\r", "\n").splitlines() if "s2r: error:" in ln)
    assert expect in line, line
    assert _snapshot(tmp_path) == {}, "the command wrote into the working folder"
    assert _snapshot(Path(inputs["dir"])) == before_in, "the command changed an input file"


# --- the natural forms are accepted -------------------------------------------------------
def test_negative_numbers_the_natural_way(capsys):
    outs = []
    for argv in (["robot", "ik", "--target", "-0.2,-0.2,0.015", "--frame", "world", "--json"],
                 ["robot", "ik", "--target", "-0.2", "-0.2", "0.015", "--frame", "world", "--json"],
                 ["robot", "ik", "--target=-0.2,-0.2,0.015", "--frame", "world", "--json"]):
        assert main(argv) == 0
        outs.append(json.loads(capsys.readouterr().out)["q"])
    assert np.allclose(outs[0], outs[1]) and np.allclose(outs[0], outs[2])
    assert main(["robot", "fk", "--q", "-1.57", "-1.2", "1.5", "-1.9", "-1.57", "0", "--json"]) == 0
    a = json.loads(capsys.readouterr().out)["pusher_base"]
    assert main(["robot", "fk", "--q", "-1.57,-1.2,1.5,-1.9,-1.57,0", "--json"]) == 0
    assert np.allclose(a, json.loads(capsys.readouterr().out)["pusher_base"])


def test_world_board_file_takes_a_synth_calib_truth(tmp_path):
    """The placement `synth calib` writes is what `--world-board-file` reads (a file or its folder)."""
    import argparse

    from s2r.commands.calibrate import _world_board

    T = np.array([[1.0, 0, 0, -0.14], [0, -1.0, 0, 0.1], [0, 0, -1.0, 0.004], [0, 0, 0, 1]])
    doc = {"format": "s2r.synth_calib", "version": 1, "reference_view": 0, "T_world_board": T.tolist(),
           "views": [{"index": 0, "T_world_board": T.tolist(), "images": {}}]}
    (tmp_path / "truth.yaml").write_text(yaml.safe_dump(doc))
    for src in (tmp_path / "truth.yaml", tmp_path):
        ns = argparse.Namespace(world_board=None, world_board_file=str(src), captures=str(tmp_path), reference_view=0)
        assert np.allclose(_world_board(ns), T)
    # without a placement flag, synthetic captures use their truth.yaml
    ns = argparse.Namespace(world_board=None, world_board_file=None, captures=str(tmp_path), reference_view=0)
    assert np.allclose(_world_board(ns), T)


def test_assumed_board_placement_warns(tmp_path, capsys):
    import argparse

    from s2r.commands.calibrate import _world_board

    ns = argparse.Namespace(world_board=None, world_board_file=None, captures=str(tmp_path), reference_view=0)
    T = _world_board(ns)
    assert np.allclose(T[:3, 3], 0) and "s2r: warning: no --world-board given" in capsys.readouterr().err


# --- interruptions ------------------------------------------------------------------------
def _interrupt(argv: list[str], cwd: Path, marker: str, delay: float, timeout: float = 120) -> tuple[int, str]:
    """Start ``python -m s2r.cli ARGV``, wait until ``marker`` shows on stderr, then SIGINT."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen([sys.executable, "-m", "s2r.cli", *argv], cwd=cwd, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    buf = bytearray()
    seen = threading.Event()

    def read() -> None:
        while chunk := p.stderr.read1(4096):
            buf.extend(chunk)
            if marker.encode() in buf:
                seen.set()

    t = threading.Thread(target=read, daemon=True)
    t.start()
    try:
        assert seen.wait(timeout), f"{marker!r} never showed: {bytes(buf)[-500:]!r}"
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        rc = p.wait(timeout)
    finally:
        if p.poll() is None:
            p.kill()
    t.join(5)
    return rc, buf.decode(errors="replace")


def _check_interrupted(rc: int, err: str) -> None:
    assert rc == 130, (rc, err[-800:])
    assert "s2r: interrupted" in err and "Traceback" not in err and "s2r: error" not in err, err[-800:]


@pytest.mark.slow
def test_interrupted_synth_calib_leaves_no_folder(tmp_path):
    rc, err = _interrupt(["synth", "calib", "--out", "calib", "--views", "400"], tmp_path, "synth calib", 0.5)
    _check_interrupted(rc, err)
    assert os.listdir(tmp_path) == [], "a partial calibration folder (or its temporary) was left"


@pytest.mark.slow
def test_interrupted_estimate_writes_nothing(tmp_path):
    rec = ROOT / "fixtures" / "rig_synthetic.yaml"
    # a small synthetic recording, outside the working folder
    src = tmp_path / "in"
    src.mkdir()
    # 30 frames: with 12, a fast estimate once finished (rc 0) before the interrupt landed
    assert main(["synth", "record", "--out", str(src / "rec.h5"), "--frames", "30", "--no-robot"]) == 0
    work = tmp_path / "work"
    work.mkdir()
    # at the start, and once the first frame is done (its per-frame postfix "N ms L0:ok ...",
    # printed at every frame; not a fixed delay: on a loaded machine a 0.6 s delay once landed
    # after the whole estimate had finished; not a count "2/6" either: tqdm may skip counts)
    for k, marker in enumerate(("estimate", " ms L0:")):
        rc, err = _interrupt(["estimate", str(src / "rec.h5"), "--rig", str(rec), "--out", "p.h5", "--rrd", "p.rrd"],
                             work, marker, 0.0)
        _check_interrupted(rc, err)
        assert os.listdir(work) == [], k


@pytest.mark.slow
def test_interrupted_run_leaves_a_complete_rrd_that_says_so(tmp_path):
    rc, err = _interrupt(["run", "--rrd", "run.rrd", "--no-shadows", "--ideal-sensors"], tmp_path, "episode", 1.0)
    _check_interrupted(rc, err)
    assert os.listdir(tmp_path) == ["run.rrd"]  # no temporary left beside it
    cli = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if os.access(cli, os.X_OK):
        out = subprocess.run([cli, "rrd", "print", "run.rrd"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and "/log/status" in out.stdout, out.stderr[-500:]


# --- property tests -----------------------------------------------------------------------
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
COORD = ANY_FLOAT | st.floats(-0.5, 0.5)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cmds=st.lists(st.tuples(st.tuples(COORD, COORD, COORD), st.none() | ANY_FLOAT | st.floats(0, 50)),
                     min_size=1, max_size=12),
       mode=st.sampled_from(["clamp", "refuse"]), yaw=st.floats(0.0, 2 * math.pi),
       base_xy=st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)))
def test_no_target_leaves_the_safety_envelope(cmds, mode, yaw, base_xy):
    from s2r.core.errors import SafetyError
    from s2r.robot.safety import SafetyConfig, SafetyEnvelope

    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = base_xy
    env = SafetyEnvelope(SafetyConfig(mode=mode), T_world_base=T)
    cfg = env.config
    lo = np.array([*cfg.workspace.min[:2], max(cfg.workspace.min[2], cfg.tip_z_min_m)])
    hi = np.array([*cfg.workspace.max[:2], min(cfg.workspace.max[2], cfg.tip_z_max_m)])
    last = last_t = None
    for p, t in cmds:
        try:
            q = env.check_target_world(p, t).value
        except SafetyError:
            continue
        assert np.all(np.isfinite(q)) and np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9), q
        pb = env.world_to_base(q)
        assert math.hypot(pb[0], pb[1]) >= cfg.min_base_radius_m - 1e-9, q
        if last is not None:
            step = float(np.linalg.norm(q - last))
            assert step <= cfg.max_tip_step_m + 1e-9
            if t is not None and last_t is not None and t - last_t > 0:
                assert step <= cfg.max_tip_speed_mps * (t - last_t) + 1e-9
        last, last_t = q, t


LIMITS = ("tip_z_min_m", "min_base_radius_m", "max_tip_speed_mps", "max_tip_step_m", "max_joint_speed",
          "max_joint_step_rad", "tcp_offset_m")


@settings(max_examples=200, deadline=None)
@given(name=st.sampled_from(LIMITS), value=ANY_FLOAT)
def test_safety_limits_must_be_finite_and_positive(name, value):
    from s2r.core.errors import SafetyError
    from s2r.robot.safety import SafetyConfig

    try:
        cfg = SafetyConfig(**{name: value})
    except SafetyError:
        assert not (math.isfinite(value) and value > 0) or name in ("tip_z_min_m", "max_joint_speed")
        return
    v = getattr(cfg, name)
    assert math.isfinite(v) and v > 0


@settings(max_examples=200, deadline=None)
@given(value=ANY_FLOAT | st.integers(-(2**40), 2**40))
def test_argument_types_accept_exactly_the_valid_values(value):
    import argparse

    from s2r import argtypes as at

    text = repr(value) if isinstance(value, float) else str(value)
    pos = at.positive_float()
    if math.isfinite(float(value)) and float(value) > 0:
        assert pos(text) == float(value)
    else:
        with pytest.raises(argparse.ArgumentTypeError):
            pos(text)
    if isinstance(value, int):
        if 0 <= value <= at.SEED_MAX:
            assert at.seed(text) == value
        else:
            with pytest.raises(argparse.ArgumentTypeError):
                at.seed(text)
    else:
        with pytest.raises(argparse.ArgumentTypeError):
            at.seed(text)
    vec = at.float_list(3)
    ok = isinstance(value, int) or math.isfinite(value)
    if ok:
        assert vec(f"{text},{text},{text}") == [float(value)] * 3
    else:
        with pytest.raises(argparse.ArgumentTypeError):
            vec(f"{text},0,0")


@settings(max_examples=100, deadline=None)
@given(xyz=st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-10, 10)), sep=st.sampled_from([",", " "]))
def test_negative_numbers_parse_as_values(xyz, sep):
    """``--target X Y Z`` and ``--target X,Y,Z`` read the same numbers, negative ones included."""
    from s2r.cli import build_parser

    parser = build_parser()
    text = [repr(v) for v in xyz]
    argv = ["robot", "ik", "--target", *text] if sep == " " else ["robot", "ik", "--target", ",".join(text)]
    args = parser.parse_args(argv)
    assert args.target == list(xyz)
