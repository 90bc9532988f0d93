"""Rig extrinsics by bundle adjustment on exact synthetic captures; depth check; bad input."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from calib.boards import parse_board_spec
from calib.capture import load_capture
from calib.extrinsics import compare_to_truth
from calib.pipeline import RigCalibConfig, calibrate_rig
from calib.synthetic import make_rig_capture, write_capture_dir
from s2r.cli import main
from s2r.defaults import default_rig
from s2r.core.errors import S2RError
from transforms.rig import load_rig, save_rig
from transforms.rigid import rotation_angle, translation_distance

SPEC = parse_board_spec("charuco:7x5:0.04:0.03:DICT_5X5_100")
RIG = default_rig()


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory):
    cap = make_rig_capture(SPEC, RIG.cameras, n_poses=10, seed=0, max_tilt_deg=45)
    d = tmp_path_factory.mktemp("calib_capture")
    write_capture_dir(cap, str(d), depth=True, depth_scale_error={"cam2": 0.01})
    return cap, d


def _errors(rig, cap):
    return {n: (translation_distance(c.T_world_cam, cap.T_world_cam[n]) * 1000,
                float(np.degrees(rotation_angle(c.T_world_cam, cap.T_world_cam[n])))) for n, c in rig.cameras.items()}


def test_known_intrinsics_extrinsics_and_depth(capture_dir):
    cap, d = capture_dir
    known = {n: (c.K, c.dist) for n, c in RIG.cameras.items()}
    rig, report, text = calibrate_rig(load_capture(d), RigCalibConfig(SPEC, cap.T_world_board[0], intrinsics=known,
                                                                       progress=False))
    for n, (mm, deg) in _errors(rig, cap).items():
        assert mm < 0.5 and deg < 0.05, (n, mm, deg)
    ext = report["extrinsics"]
    assert ext["shape_rms_mm"] < 0.5 and ext["reference_rms_mm"] < 0.2
    assert all(v["leave_one_out_mm"] < 1.0 for v in ext["cameras"].values())
    # depth: cam2's depth is 1% too far -> flagged, the others not
    dep = ext["depth"]
    assert dep["cam2"]["flagged"] and abs(dep["cam2"]["scale"] - 1.01) < 0.002
    assert all(not dep[c]["flagged"] and abs(dep[c]["scale"] - 1) < 0.002 for c in ("cam0", "cam1", "cam3"))
    assert "geometry: triangulated board shape" in text
    assert rig.extra["calibration"]["cameras"]["cam0"]["views"] >= 3


def test_free_intrinsics(capture_dir):
    cap, d = capture_dir
    rig, report, _ = calibrate_rig(load_capture(d), RigCalibConfig(SPEC, cap.T_world_board[0], progress=False))
    for n, c in rig.cameras.items():
        assert abs(c.fx / 615.0 - 1) < 0.005 and abs(c.fy / 615.0 - 1) < 0.005, (n, c.fx, c.fy)
    for n, (mm, deg) in _errors(rig, cap).items():
        assert mm < 2.0 and deg < 0.2, (n, mm, deg)
    assert set(report["intrinsics_initial"]) == {"cam0", "cam1", "cam2", "cam3"}


def test_cli_extrinsics_writes_rig(capture_dir, tmp_path, capsys):
    cap, d = capture_dir
    rig_in = tmp_path / "intrinsics_rig.yaml"
    save_rig(RIG, rig_in)
    T = cap.T_world_board[0]
    out = tmp_path / "rig.yaml"
    yaw = np.degrees(np.arctan2(T[1, 0], T[0, 0]))
    rc = main(["calibrate", "extrinsics", "--captures", str(d), "--board", str(SPEC), "--rig", str(rig_in),
               f"--world-board={T[0, 3]},{T[1, 3]},{T[2, 3]},{yaw}", "--out", str(out),
               "--report", str(tmp_path / "rep.json"), "--json"])
    assert rc == 0
    rig = load_rig(out)
    assert "calibration" in rig.extra and rig.extra["calibration"]["board"] == str(SPEC)
    assert max(mm for mm, _ in _errors(rig, cap).values()) < 0.5
    assert (tmp_path / "rep.txt").read_text().startswith("extrinsics")
    assert translation_distance(rig.T_world_base, RIG.T_world_base) == 0.0  # kept from --rig


def test_camera_that_never_sees_the_board(capture_dir, tmp_path):
    cap, d = capture_dir
    dd = tmp_path / "cap"
    shutil.copytree(d, dd)
    import cv2

    for p in (dd / "cam3").glob("v*.png"):
        if not p.stem.endswith("_depth"):
            cv2.imwrite(str(p), np.full((480, 640), 128, np.uint8))
    known = {n: (c.K, c.dist) for n, c in RIG.cameras.items()}
    with pytest.raises(S2RError, match=r"camera 'cam3' never sees the board \(0 usable views of \d+ images\)"):
        calibrate_rig(load_capture(dd), RigCalibConfig(SPEC, cap.T_world_board[0], intrinsics=known, progress=False))


def test_unreadable_image_and_missing_reference(capture_dir, tmp_path):
    cap, d = capture_dir
    dd = tmp_path / "cap"
    shutil.copytree(d, dd)
    bad = dd / "cam1" / "v001.png"
    bad.write_bytes(b"not a png")
    known = {n: (c.K, c.dist) for n, c in RIG.cameras.items()}
    with pytest.raises(S2RError, match=r"v001\.png: cannot read this image"):
        calibrate_rig(load_capture(dd), RigCalibConfig(SPEC, cap.T_world_board[0], intrinsics=known, progress=False))
    # the reference view missing everywhere
    dd2 = tmp_path / "cap2"
    shutil.copytree(d, dd2)
    for p in dd2.glob("cam*/v000*.png"):
        p.unlink()
    with pytest.raises(S2RError, match="no camera sees the reference board"):
        cfg = RigCalibConfig(SPEC, cap.T_world_board[0], intrinsics=known, progress=False)
        c = load_capture(dd2)
        c.stems.insert(0, "v000")
        for cam in c.cameras:
            c.images[cam].insert(0, None)
            c.depth[cam].insert(0, None)
        calibrate_rig(c, cfg)


def test_cli_error_exit(tmp_path, capsys):
    rc = main(["calibrate", "extrinsics", "--captures", str(tmp_path / "nope"), "--board", str(SPEC)])
    assert rc == 2 and "does not exist" in capsys.readouterr().err
