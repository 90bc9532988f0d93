"""`s2r estimate` / `s2r colors`: poses file layout, metrics, and errors on bad input."""

from __future__ import annotations

import copy
import json

import h5py
import numpy as np
import pytest

from perception.offline import estimate_recording
from perception.pose import T_from_planar
from perception.posesfile import read_poses
from perception.raycast import render_views, scaled_rig
from s2r.cli import main
from s2r.defaults import default_rig
from s2r.core.errors import ConfigError
from s2r.recording import RecordingWriter
from transforms.rig import save_rig

FRAMES = 3


def _truth(i: int) -> dict[str, np.ndarray]:
    return {"L0": T_from_planar([0.02 + 0.004 * i, -0.04, 0.5 + 0.03 * i]),
            "L1": T_from_planar([-0.06, 0.07 - 0.003 * i, -1.9])}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("perc_io")
    rig = scaled_rig(default_rig(), 0.5)
    rig_path = d / "rig.yaml"
    # 320 x 240 images: keep the default density (stride 2 at 640 x 480) with stride 1
    (d / "perc.yaml").write_text("perception:\n  pixel_stride: 1\n")
    save_rig(rig, rig_path)
    frames = [render_views(rig, _truth(i), noise=True, rng=np.random.default_rng(i)) for i in range(FRAMES)]
    rec = d / "rec.h5"
    with RecordingWriter(rec, rig.cameras) as w:
        for i, fr in enumerate(frames):
            w.append({n: c for n, (c, _) in fr.items()}, {n: dd for n, (_, dd) in fr.items()}, 0.1 * i, _truth(i))
    # a recording without T_world_cam attributes
    bare_cams = copy.deepcopy(rig.cameras)
    for c in bare_cams.values():
        c.T_world_cam = None
    bare = d / "bare.h5"
    with RecordingWriter(bare, bare_cams) as w:
        fr = frames[0]
        w.append({n: c for n, (c, _) in fr.items()}, {n: dd for n, (_, dd) in fr.items()}, 0.0)
    # cam1 has all-zero depth
    dead = d / "dead.h5"
    with RecordingWriter(dead, rig.cameras) as w:
        fr = frames[0]
        w.append({n: c for n, (c, _) in fr.items()},
                 {n: (np.zeros_like(dd) if n == "cam1" else dd) for n, (_, dd) in fr.items()}, 0.0)
    # a rig without cam3
    small = copy.deepcopy(rig)
    del small.cameras["cam3"]
    small_path = d / "rig_small.yaml"
    save_rig(small, small_path)
    return {"dir": d, "rig": rig_path, "rec": rec, "bare": bare, "dead": dead, "rig_small": small_path,
            "cfg": d / "perc.yaml"}


def test_poses_file_layout_and_metrics(data):
    out = data["dir"] / "poses.h5"
    m = estimate_recording(data["rec"], out, rig_path=data["rig"], config_path=data["cfg"], progress=False)
    assert m["frames"] == FRAMES
    assert m["found_fraction"] == {"L0": 1.0, "L1": 1.0}
    assert m["trans_err_mm_median"] < 1.0 and m["yaw_err_deg_median"] < 0.5
    assert m["trans_err_mm_p95"] < 3.0 and m["yaw_err_deg_p95"] < 1.0
    assert set(m["per_block"]) == {"L0", "L1"} and m["latency_ms_median"] > 0
    with h5py.File(out, "r") as f:
        assert f.attrs["format"] == "s2r.poses" and int(f.attrs["version"]) == 1
        assert f["stamp"].shape == (FRAMES,) and np.allclose(f["stamp"][()], [0.0, 0.1, 0.2])
        for b in ("L0", "L1"):
            g = f[f"blocks/{b}"]
            assert g["T_world_block"].shape == (FRAMES, 4, 4) and g["T_world_block"].dtype == np.float64
            assert g["pose2d"].shape == (FRAMES, 3)
            assert g["status"].dtype == np.uint8 and list(g["status"][()]) == [1, 1, 1]
            assert "1 = found" in g["status"].attrs["encoding"]
            assert g["keypoints_sim"].shape == (FRAMES, 7, 2)
            for q in ("fitness", "rmse_m", "n_points", "n_cameras", "mode"):
                assert g[f"quality/{q}"].shape == (FRAMES,)
            assert list(g["quality/mode"][()]) == [2, 1, 1]  # init, then tracked
    p = read_poses(out)
    T = p["blocks"]["L0"]["T_world_block"][2]
    assert np.linalg.norm(T[:3, 3] - _truth(2)["L0"][:3, 3]) < 1e-3


def test_cli_json_and_rig_from_recording(data, capsys):
    out = data["dir"] / "poses_cli.h5"
    rrd = data["dir"] / "est.rrd"
    rc = main(["estimate", str(data["rec"]), "--out", str(out), "--config", str(data["cfg"]), "--json",
               "--skip-camera", "cam2", "--rrd", str(rrd)])
    assert rc == 0
    assert rrd.stat().st_size > 10_000  # images, cloud, meshes, keypoints over 3 frames
    m = json.loads(capsys.readouterr().out)
    for k in ("frames", "found_fraction", "latency_ms_median", "trans_err_mm_median", "trans_err_mm_p95",
              "yaw_err_deg_median", "yaw_err_deg_p95"):
        assert k in m
    assert m["cameras"] == ["cam0", "cam1", "cam3"] and m["found_fraction"]["L1"] == 1.0


def test_missing_camera_in_rig(data):
    out = data["dir"] / "never.h5"
    with pytest.raises(ConfigError, match="cam3"):
        estimate_recording(data["rec"], out, rig_path=data["rig_small"], progress=False)
    assert not out.exists()


def test_no_extrinsics_needs_rig(data):
    out = data["dir"] / "never.h5"
    with pytest.raises(ConfigError, match="--rig"):
        estimate_recording(data["bare"], out, progress=False)
    assert not out.exists()


def test_all_zero_depth_is_refused_before_work(data, capsys):
    out = data["dir"] / "never.h5"
    rc = main(["estimate", str(data["dead"]), "--rig", str(data["rig"]), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "cam1" in err and "all-zero depth" in err and not out.exists()
    # skipping the dead camera works
    m = estimate_recording(data["dead"], data["dir"] / "skip.h5", rig_path=data["rig"], config_path=data["cfg"],
                           skip_cameras=("cam1",), progress=False)
    assert m["found_fraction"] == {"L0": 1.0, "L1": 1.0}


def test_not_a_recording(data, capsys):
    bad = data["dir"] / "bad.h5"
    with h5py.File(bad, "w") as f:
        f.attrs["format"] = "something else"
    out = data["dir"] / "never.h5"
    rc = main(["estimate", str(bad), "--rig", str(data["rig"]), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "s2r.recording" in err and not out.exists()


def test_colors_proposes_ranges_around_defaults(data, capsys):
    rc = main(["colors", "--recording", str(data["rec"]), "--rig", str(data["rig"]), "--json"])
    assert rc == 0
    m = json.loads(capsys.readouterr().out)
    from perception.config import hue_of_rgb
    from transforms.blocks import BLOCKS

    for b in ("L0", "L1"):
        r = m["colors"][b]
        h = hue_of_rgb(BLOCKS[b].color_rgb)
        assert r["h_lo"] <= h <= r["h_hi"] and r["h_hi"] - r["h_lo"] < 25
        assert m["pixels"][b] > 200
