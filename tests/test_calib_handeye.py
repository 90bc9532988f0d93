"""Robot base (eye-to-hand) from 30 poses with 0.3 px image and 0.5 mm / 0.02 deg robot noise."""

from __future__ import annotations

import numpy as np
import pytest

from calib.boards import Detection, parse_board_spec
from calib.extrinsics import locate_board
from calib.geometry import project_points
from calib.handeye import calibrate_robot_base
from calib.synthetic import board_visible, random_board_poses
from s2r.defaults import default_rig
from s2r.core.errors import S2RError
from transforms.rigid import apply, invert, make_T, rotation_angle, translation_distance
from transforms.rotations import rpy_to_matrix

SPEC = parse_board_spec("charuco:7x5:0.04:0.03:DICT_5X5_100")
RIG = default_rig()
X_TRUE = RIG.T_world_base
Y_TRUE = make_T(rpy_to_matrix([0.1, -0.05, 0.3]), [0.02, -0.03, 0.01])  # T_tool0_board
CAMS = {n: (c.K, c.dist, c.T_world_cam) for n, c in RIG.cameras.items()}


def _poses(seed, n=30, noise=True, max_tilt=35.0):
    rng = np.random.default_rng(seed)
    obj = SPEC.object_points()
    fk, obs = [], {c: [] for c in CAMS}
    while len(fk) < n:
        T = random_board_poses(SPEC, 1, rng, max_tilt_deg=max_tilt)[0]
        vis = [c for c, m in RIG.cameras.items()
               if board_visible(SPEC, m.K, invert(m.T_world_cam) @ T, 640, 480, max_view_angle_deg=60)]
        if not vis:
            continue
        T_bt = invert(X_TRUE) @ T @ invert(Y_TRUE)
        if noise:
            T_bt = T_bt @ make_T(rpy_to_matrix(np.radians(rng.normal(0, 0.02, 3))), rng.normal(0, 0.0005, 3))
        fk.append(T_bt)
        for c, m in RIG.cameras.items():
            if c in vis:
                uv = project_points(apply(invert(m.T_world_cam) @ T, obj), m.K, None) + rng.normal(0, 0.3, (len(obj), 2))
                obs[c].append(Detection(np.arange(len(obj)), obj, uv, (640, 480)))
            else:
                obs[c].append(None)
    return fk, obs


@pytest.mark.parametrize("seed", [1, 3])
def test_base_from_30_noisy_poses(seed):
    fk, obs = _poses(seed)
    Twb = [locate_board({c: obs[c][i] for c in CAMS}, CAMS)[0] for i in range(len(fk))]
    r = calibrate_robot_base(fk, Twb, SPEC, obs, CAMS)
    assert translation_distance(r.T_world_base, X_TRUE) * 1000 < 2.0
    assert np.degrees(rotation_angle(r.T_world_base, X_TRUE)) < 0.1
    assert translation_distance(r.T_tool0_board, Y_TRUE) * 1000 < 2.0
    assert len(r.per_pose_mm) == 30 and r.rms_mm < 2.0 and 0.2 < r.rms_px < 1.0
    assert "robot base" in r.summary()


def test_degenerate_and_too_few_poses():
    fk, obs = _poses(5, n=8, noise=False)
    Twb = [locate_board({c: obs[c][i] for c in CAMS}, CAMS)[0] for i in range(len(fk))]
    R0 = fk[0][:3, :3]
    fk_flat = [make_T(R0, T[:3, 3]) for T in fk]  # translations only
    with pytest.raises(S2RError, match="degenerate for hand-eye.*two different axes"):
        calibrate_robot_base(fk_flat, Twb, SPEC)
    with pytest.raises(S2RError, match=r"only 3 robot poses"):
        calibrate_robot_base(fk[:3], Twb[:3], SPEC)
