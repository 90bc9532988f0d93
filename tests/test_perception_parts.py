"""Pieces of the perception pipeline: colour config, segmentation, models, cloud ops."""

from __future__ import annotations

import numpy as np
import pytest

from perception.cloud import CameraGeometry, backproject_pixels, voxel_downsample
from perception.config import HueRange, PerceptionConfig, default_hue_range, hue_of_rgb
from perception.models import block_model, extrude_mesh
from perception.pose import T_from_planar, planar_from_T
from perception.segment import block_pixels, hue_mask, propose_hue_range
from s2r.defaults import default_rig
from s2r.core.errors import ConfigError
from transforms.blocks import BLOCK_HEIGHT_M, BLOCKS


def test_default_hues_follow_block_colours():
    assert abs(hue_of_rgb(BLOCKS["L0"].color_rgb) - 102.4) < 0.5  # blue, OpenCV 0..180
    assert abs(hue_of_rgb(BLOCKS["L1"].color_rgb) - 13.9) < 0.5  # orange
    r = default_hue_range("L1")
    assert r.h_lo < 13.9 < r.h_hi


def test_hue_mask_wraps_through_zero_and_tolerates_shading():
    hsv = np.array([[[178, 200, 200], [2, 200, 60], [10, 200, 200], [2, 30, 200]]], np.uint8)
    m = hue_mask(hsv, HueRange(170, 5, s_min=90, v_min=40))
    assert (m[0] > 0).tolist() == [True, True, False, False]  # dark but saturated red passes; grey fails


def test_block_pixels_roi_and_stride():
    img = np.full((40, 60, 3), 200, np.uint8)
    img[10:20, 30:50] = BLOCKS["L1"].color_rgb
    r = {"L1": default_hue_range("L1")}
    ys, xs = block_pixels(img, r, erode_px=0)["L1"]
    assert len(ys) == 200 and ys.min() == 10 and xs.max() == 49
    ys, xs = block_pixels(img, r, erode_px=1, rois={"L1": (0, 0, 40, 40)})["L1"]
    assert len(ys) == 8 * 9 and xs.max() == 39  # eroded inside, cut at the roi edge (x < 40)
    ys, xs = block_pixels(img, r, erode_px=0, stride=2)["L1"]
    assert len(ys) == 50 and np.all(ys % 2 == 0)


def test_propose_hue_range_covers_the_pixels():
    rng = np.random.default_rng(0)
    h = np.clip(rng.normal(100, 2, 500), 0, 179)
    pix = np.column_stack([h, rng.uniform(150, 255, 500), rng.uniform(60, 255, 500)]).astype(np.uint8)
    r = propose_hue_range(pix)
    assert r.h_lo < 96 and r.h_hi > 104 and r.h_hi - r.h_lo < 20


def test_config_from_dict_errors_and_colours():
    c = PerceptionConfig.from_dict({"colors": {"L0": {"h_lo": 95, "h_hi": 110}}, "voxel_m": 0.004})
    assert c.colors["L0"].h_lo == 95 and c.colors["L1"] == default_hue_range("L1") and c.voxel_m == 0.004
    with pytest.raises(ConfigError, match="unknown keys"):
        PerceptionConfig.from_dict({"voxel": 0.004})
    with pytest.raises(ConfigError, match="registration"):
        PerceptionConfig(registration="icp")


def test_block_model_from_shared_geometry():
    mesh = extrude_mesh("L0")
    assert mesh.is_watertight and abs(mesh.volume - 6300e-6 * BLOCK_HEIGHT_M) < 1e-9
    m = block_model("L1")
    assert m.points[:, 2].min() > 0 and abs(m.points[:, 2].max() - BLOCK_HEIGHT_M) < 1e-12  # no bottom face
    top = m.normals[:, 2] > 0.5
    assert abs(top.sum() * 0.002**2 - 4500e-6) < 1e-4  # top samples cover the area (4500 mm^2)
    assert m.inside_fraction(np.array([[0.0, 0.015], [0.0, 0.045], [0.045, 0.045]])) == pytest.approx(2 / 3)


def test_backproject_round_trip():
    rig = default_rig()
    g = CameraGeometry.from_camera(rig.cameras["cam1"])
    P = np.array([[0.01, 0.02, 0.03], [-0.1, 0.05, 0.0]])
    uv, z = g.project(P)
    depth = np.zeros((g.height, g.width), np.uint16)
    px = np.rint(uv).astype(int)
    depth[px[:, 1], px[:, 0]] = np.rint(z * 1000).astype(np.uint16)
    Q = backproject_pixels(g, depth, px[:, 1], px[:, 0])
    assert np.max(np.linalg.norm(Q - P, axis=1)) < 0.0015  # pixel + 1 mm depth quantisation


def test_voxel_downsample_means():
    P = np.array([[0.0001, 0.0001, 0.0001], [0.0009, 0.0009, 0.0009], [0.0051, 0.0, 0.0]])
    Q = voxel_downsample(P, 0.001)
    assert len(Q) == 2 and np.allclose(sorted(Q[:, 0]), [0.0005, 0.0051])


def test_planar_pose_round_trip():
    p = np.array([0.1, -0.2, 2.9])
    assert np.allclose(planar_from_T(T_from_planar(p)), p)
