"""Rig files: round trip, validation errors that name the camera and field, and `s2r verify transforms`."""

import copy
import json

import numpy as np
import pytest
import yaml

from s2r.cli import main
from s2r.defaults import DEFAULT_RIG_PATH, default_rig
from s2r.core.errors import ConfigError
from transforms.rig import load_rig, rig_from_dict, save_rig


@pytest.fixture(scope="module")
def rig_doc():
    return default_rig().to_dict()


def test_rig_round_trip(tmp_path):
    rig = default_rig()
    path = tmp_path / "rig.yaml"
    save_rig(rig, path)
    back = load_rig(path)
    assert set(back.cameras) == {"cam0", "cam1", "cam2", "cam3"}
    for name, cam in rig.cameras.items():
        assert np.array_equal(back.cameras[name].K, cam.K)
        assert np.array_equal(back.cameras[name].T_world_cam, cam.T_world_cam)
    assert np.array_equal(back.T_world_base, rig.T_world_base)
    assert back.sim_mapping == rig.sim_mapping


def test_shipped_default_rig_is_the_default_geometry():
    shipped = load_rig(DEFAULT_RIG_PATH)
    ref = default_rig()
    for name, cam in ref.cameras.items():
        assert np.allclose(shipped.cameras[name].T_world_cam, cam.T_world_cam, atol=1e-12)


def test_unknown_keys_are_ignored(rig_doc):
    d = copy.deepcopy(rig_doc)
    d["lab_notes"] = {"who": "me"}
    d["cameras"]["cam0"]["serial"] = "123"
    assert rig_from_dict(d).extra["lab_notes"] == {"who": "me"}


def _broken(rig_doc, edit):
    d = copy.deepcopy(rig_doc)
    edit(d)
    return d


@pytest.mark.parametrize(
    "edit, pattern",
    [
        (lambda d: d["cameras"]["cam2"].pop("K"), r"camera 'cam2': missing field 'K'"),
        (lambda d: d["cameras"]["cam1"].pop("T_world_cam"), r"camera 'cam1': missing field 'T_world_cam'"),
        (lambda d: d["cameras"]["cam3"].__setitem__("K", [[615, 0, 320], [0, 615, 240]]), r"cam3'\.K: has shape \(2, 3\)"),
        (
            lambda d: d["cameras"]["cam0"].__setitem__("T_world_cam", np.diag([1.0, 1.0, -1.0, 1.0]).tolist()),
            r"cam0'\.T_world_cam: not a rigid transform: its rotation has det = -1",
        ),
        (
            lambda d: d["cameras"]["cam0"].__setitem__("T_world_cam", np.diag([1.0, 1.1, 1.0, 1.0]).tolist()),
            r"cam0'\.T_world_cam: not a rigid transform: its rotation is not orthonormal",
        ),
        (lambda d: d["cameras"]["cam0"].__setitem__("dist", [0.1, 0.2]), r"cam0'\.dist: expected 5 coefficients"),
        (lambda d: d["cameras"]["cam0"].__setitem__("depth_scale", -1), r"cam0'\.depth_scale: must be positive"),
        (lambda d: d.__setitem__("format", "other"), r"field 'format' is 'other'"),
        (lambda d: d.pop("cameras"), r"field 'cameras' must be a non-empty mapping"),
        (lambda d: d["sim_mapping"].__setitem__("linear", [[0.001, 0], [0, -0.001]]), r"sim_mapping\.linear .*reflection"),
        (lambda d: d["robot"].__setitem__("T_world_base", np.eye(3).tolist()), r"robot\.T_world_base: has shape \(3, 3\)"),
    ],
)
def test_malformed_rigs_name_camera_and_field(rig_doc, tmp_path, edit, pattern):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(_broken(rig_doc, edit)))
    with pytest.raises(ConfigError, match=pattern) as exc:
        load_rig(path)
    assert str(path) in str(exc.value)


def test_missing_and_unparsable_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_rig(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("cameras: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_rig(bad)


def test_verify_transforms_default_rig_json(capsys):
    assert main(["verify", "transforms", "--rig", str(DEFAULT_RIG_PATH), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True
    assert out["max_roundtrip_error_m"] < 1e-9
    assert len(out["cameras"]) == 4
    cam0 = out["cameras"][0]
    assert abs(cam0["distance_to_centre_m"] - 0.8) < 1e-9
    assert np.allclose(cam0["looks_at_table_xy"], [0, 0], atol=1e-9)


def test_verify_transforms_bad_rig_exits_2_with_message(rig_doc, tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(_broken(rig_doc, lambda d: d["cameras"]["cam2"].pop("K"))))
    assert main(["verify", "transforms", "--rig", str(path)]) == 2
    err = capsys.readouterr().err
    assert "camera 'cam2': missing field 'K'" in err and "Traceback" not in err


def test_verify_transforms_flags_camera_looking_up(rig_doc, tmp_path, capsys):
    d = copy.deepcopy(rig_doc)
    T = np.array(d["cameras"]["cam1"]["T_world_cam"])
    T[:3, :3] = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # flip the optical axis upwards
    d["cameras"]["cam1"]["T_world_cam"] = T.tolist()
    path = tmp_path / "up.yaml"
    path.write_text(yaml.safe_dump(d))
    assert main(["verify", "transforms", "--rig", str(path), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False
    assert any("cam1" in p and "does not look down" in p for p in out["problems"])


def test_cli_help_lists_groups(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for group in ("run", "record", "estimate", "calibrate", "verify", "synth", "robot", "pushl", "policy"):
        assert f"    {group}" in out, group
