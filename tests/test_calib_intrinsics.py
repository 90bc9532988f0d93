"""Board specs, exact synthetic rendering, intrinsics (rejection, coverage, degeneracy), RealSense import."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib.boards import BoardDetector, Detection, parse_board_spec
from calib.geometry import project_points
from calib.intrinsics import IntrinsicsConfig, calibrate_intrinsics, load_realsense_json
from calib.synthetic import camera_views, render_board, table_board_pose
from s2r.defaults import default_intrinsics, default_rig
from s2r.core.errors import ConfigError, S2RError
from transforms.rigid import apply, invert

SPEC = parse_board_spec("charuco:7x5:0.04:0.03:DICT_5X5_100")
K = default_intrinsics()
W, H = 640, 480


def _dets_from_poses(poses, rng, noise=0.1):
    obj = SPEC.object_points()
    out = []
    for k, T in enumerate(poses):
        uv = project_points(apply(T, obj), K, None) + rng.normal(0, noise, (len(obj), 2))
        out.append(Detection(np.arange(len(obj)), obj, uv, (W, H), f"view{k}"))
    return out


@pytest.fixture(scope="module")
def rendered_views():
    rng = np.random.default_rng(1)
    poses = camera_views(SPEC, K, W, H, 10, rng)
    det = BoardDetector(SPEC)
    return [det.detect(render_board(SPEC, K, T, W, H, noise_std=2.0, rng=rng), source=f"v{k}.png")
            for k, T in enumerate(poses)]


def test_board_spec_parsing():
    s = parse_board_spec("charuco:7x5:0.04:0.03:DICT_5X5_100:legacy")
    assert (s.kind, s.nx, s.ny, s.square_m, s.marker_m, s.legacy) == ("charuco", 7, 5, 0.04, 0.03, True)
    assert s.n_corners == 24
    c = parse_board_spec("chessboard:9x6:0.025")
    assert c.n_corners == 54 and c.object_points()[-1].tolist() == pytest.approx([0.2, 0.125, 0.0])
    for bad in ("charuco:7x5:0.04:0.05:DICT_5X5_100", "charuco:7x5:0.04:0.03:DICT_NOPE", "disc:3", "chessboard:6x6:0.02"):
        with pytest.raises(ConfigError, match="board spec"):
            parse_board_spec(bad)


def test_rendered_corners_are_exact():
    """The homography renderer puts corners where the projection does: bias < 0.02 px, RMS < 0.1 px."""
    cam = default_rig().cameras["cam1"]
    T_cb = invert(cam.T_world_cam) @ table_board_pose(SPEC)
    d = BoardDetector(SPEC).detect(render_board(SPEC, cam.K, T_cb, W, H))
    assert len(d) == 24
    e = d.image_points - project_points(apply(T_cb, d.object_points), cam.K, None)
    assert np.abs(e.mean(0)).max() < 0.02
    assert np.sqrt(np.mean(np.sum(e ** 2, 1))) < 0.1


def test_intrinsics_from_rendered_views(rendered_views):
    r = calibrate_intrinsics(rendered_views, (W, H), IntrinsicsConfig(dist_model="k1k2"), camera="camA")
    d = r.to_dict()
    for key in ("fx", "fy", "cx", "cy", "dist", "rms_px", "views_used"):
        assert key in d
    assert abs(d["fx"] / K[0, 0] - 1) < 0.005 and abs(d["fy"] / K[1, 1] - 1) < 0.005
    assert abs(d["cx"] - K[0, 2]) < 3 and abs(d["cy"] - K[1, 2]) < 3
    assert d["views_used"] == 10 and d["rms_px"] < 0.2


def test_bad_view_is_rejected_and_coverage_warns():
    rng = np.random.default_rng(2)
    dets = _dets_from_poses(camera_views(SPEC, K, W, H, 8, rng), rng)
    dets[3].image_points = dets[3].image_points + rng.normal(0, 4.0, dets[3].image_points.shape)
    r = calibrate_intrinsics(dets, (W, H), camera="camB")
    assert [v.source for v in r.views if not v.used] == ["view3"]
    assert "median" in r.views[3].reason
    assert abs(r.K[0, 0] / K[0, 0] - 1) < 0.005
    # views only in the image centre: a coverage warning
    central = camera_views(SPEC, K, W, H, 6, rng, distance=(0.9, 1.0))
    r2 = calibrate_intrinsics(_dets_from_poses(central, rng), (W, H), IntrinsicsConfig(dist_model="none"))
    assert r2.coverage < 0.5 and any("cover only" in w for w in r2.warnings)


def test_degenerate_and_too_few_views():
    rng = np.random.default_rng(3)
    poses = camera_views(SPEC, K, W, H, 6, rng, tilt_deg=(0.0, 0.01))
    poses = [T.copy() for T in poses]
    for T in poses:  # all parallel to the image plane
        T[:3, :3] = np.eye(3)
    with pytest.raises(S2RError, match=r"camC: .*within .* deg.*tilted"):
        calibrate_intrinsics(_dets_from_poses(poses, rng), (W, H), camera="camC")
    with pytest.raises(S2RError, match=r"camD: 2 usable board views \(need at least 4\)"):
        calibrate_intrinsics(_dets_from_poses(camera_views(SPEC, K, W, H, 2, rng), rng), (W, H), camera="camD")


def test_realsense_import(tmp_path):
    p = tmp_path / "rs.json"
    p.write_text(json.dumps({"color": {"width": 640, "height": 480, "ppx": 321.5, "ppy": 238.25, "fx": 612.0,
                                       "fy": 611.5, "model": "distortion.inverse_brown_conrady",
                                       "coeffs": [0, 0, 0, 0, 0]}}))
    r = load_realsense_json(p)
    assert r.K.tolist() == [[612.0, 0, 321.5], [0, 611.5, 238.25], [0, 0, 1]]
    assert r.width == 640 and not r.warnings
    p.write_text(json.dumps({"width": 640, "fx": 1}))
    with pytest.raises(ConfigError, match="missing field"):
        load_realsense_json(p)
