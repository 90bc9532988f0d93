"""Recording files (SPEC 4): round trip, streaming, validation errors."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from s2r.core.errors import ConfigError
from s2r.recording import RECORDING_FORMAT, RecordingReader, RecordingWriter
from transforms.rig import CameraModel
from transforms.rigid import make_T, rotation_about_z

H, W = 12, 16


def _cams():
    K = np.array([[20.0, 0, (W - 1) / 2], [0, 20.0, (H - 1) / 2], [0, 0, 1]])
    return [
        CameraModel("cam0", W, H, K, np.zeros(5), 0.001, make_T(rotation_about_z(0.3), [0.1, 0.2, 0.5])),
        CameraModel("cam1", W, H, K * [[1.1], [1.1], [1]], np.array([0.1, -0.01, 0, 0, 0]), 0.00025, None),
    ]


def _write(path, n=5, seed=0, truth=True):
    rng = np.random.default_rng(seed)
    frames = []
    with RecordingWriter(path, _cams(), attrs={"source": "test", "seed": seed}) as w:
        for i in range(n):
            col = {c.name: rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for c in _cams()}
            dep = {c.name: rng.integers(0, 65535, (H, W), dtype=np.uint16) for c in _cams()}
            tb = {"L0": make_T(rotation_about_z(i * 0.1), [i, 0, 0]), "L1": make_T(None, [0, i, 0])} if truth else None
            tp = np.array([i, 2.0 * i, 0.01]) if truth else None
            w.append(col, dep, {"cam0": 0.1 * i, "cam1": 0.1 * i + 0.001}, tb, tp)
            frames.append((col, dep, tb, tp))
    return frames


def test_round_trip_identical(tmp_path):
    path = tmp_path / "rec.h5"
    frames = _write(path, n=5)
    assert not list(tmp_path.glob(".*tmp"))  # temp file renamed away
    with RecordingReader(path) as r:
        assert len(r) == 5 and r.camera_names == ["cam0", "cam1"]
        assert r.attrs["format"] == RECORDING_FORMAT and r.attrs["source"] == "test"
        for cam in _cams():
            m = r.cameras[cam.name]
            assert (m.width, m.height) == (W, H)
            np.testing.assert_array_equal(m.K, cam.K)
            np.testing.assert_array_equal(m.dist, cam.dist)
            assert m.depth_scale == cam.depth_scale
            if cam.T_world_cam is None:
                assert m.T_world_cam is None
            else:
                np.testing.assert_array_equal(m.T_world_cam, cam.T_world_cam)
        for i, fr in enumerate(r):
            col, dep, tb, tp = frames[i]
            assert fr.index == i
            for n in ("cam0", "cam1"):
                np.testing.assert_array_equal(fr[n].color, col[n])
                np.testing.assert_array_equal(fr[n].depth, dep[n])
                assert fr[n].color.dtype == np.uint8 and fr[n].depth.dtype == np.uint16
            assert fr["cam1"].stamp == pytest.approx(0.1 * i + 0.001, abs=0)
            assert fr["cam1"].depth_scale == 0.00025
            np.testing.assert_array_equal(fr.truth.blocks["L0"], tb["L0"])
            np.testing.assert_array_equal(fr.truth.pusher, tp)
        np.testing.assert_array_equal(r.stamps("cam0"), 0.1 * np.arange(5))
        tbs = r.truth_blocks()
        assert tbs["L1"].shape == (5, 4, 4) and r.truth_pusher().shape == (5, 3)
        # depth in metres: NaN where 0
        d = fr["cam0"].depth_m()
        np.testing.assert_allclose(d[fr["cam0"].depth > 0], fr["cam0"].depth[fr["cam0"].depth > 0] * 0.001, rtol=1e-6)


def test_no_truth_and_slicing(tmp_path):
    path = tmp_path / "rec.h5"
    _write(path, n=4, truth=False)
    with RecordingReader(path) as r:
        assert not r.has_truth and r.truth_pusher() is None and r.truth_blocks() == {}
        idx = [f.index for f in r.frames(1, None, 2, cameras=["cam1"])]
        assert idx == [1, 3]
        assert list(r[-1].views) == ["cam0", "cam1"] and r[-1].index == 3
        with pytest.raises(IndexError):
            r.frame(4)


def test_writer_error_leaves_no_file(tmp_path):
    path = tmp_path / "rec.h5"
    with pytest.raises(RuntimeError):
        with RecordingWriter(path, _cams()) as w:
            w.append({c.name: np.zeros((H, W, 3), np.uint8) for c in _cams()},
                     {c.name: np.zeros((H, W), np.uint16) for c in _cams()}, 0.0)
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_wrong_dtype(tmp_path):
    with RecordingWriter(tmp_path / "r.h5", _cams()) as w:
        with pytest.raises(ConfigError, match="camera 'cam0' depth must be uint16"):
            w.append({c.name: np.zeros((H, W, 3), np.uint8) for c in _cams()},
                     {c.name: np.zeros((H, W), np.float32) for c in _cams()}, 0.0)


def test_streaming_reads_one_frame(tmp_path):
    """Frames are chunked one per image: a frame read touches only its chunk."""
    path = tmp_path / "rec.h5"
    _write(path, n=3)
    with h5py.File(path) as f:
        assert f["cameras/cam0/color"].chunks == (1, H, W, 3)
        assert f["cameras/cam0/depth"].chunks == (1, H, W)
        assert f["cameras/cam0/color"].maxshape[0] is None


def _broken(tmp_path, mutate):
    path = tmp_path / "rec.h5"
    _write(path, n=3)
    with h5py.File(path, "a") as f:
        mutate(f)
    return path


@pytest.mark.parametrize(
    "mutate, pattern",
    [
        (lambda f: f.attrs.__setitem__("format", "something.else"), r"'/.format'.*expected 's2r.recording'"),
        (lambda f: f.attrs.__setitem__("version", 2), r"'/.version'.*expected 1"),
        (lambda f: f["cameras/cam1"].attrs.__delitem__("depth_scale"), r"'/cameras/cam1.depth_scale'.*missing"),
        (lambda f: f["cameras/cam0"].attrs.__setitem__("K", np.eye(2)), r"'/cameras/cam0.K'.*expected \(3, 3\)"),
        (lambda f: f["cameras/cam0"].attrs.__setitem__("dist", np.zeros(4)), r"cam0.dist.*expected 5"),
        (lambda f: f["cameras/cam0"].attrs.__setitem__("T_world_cam", 2 * np.eye(4)), r"T_world_cam.*not a rigid"),
        (lambda f: f["cameras/cam1/color"].resize(2, axis=0), r"'/cameras/cam1/depth': has 3 frames but '/cameras/cam1/color' has 2"),
        (lambda f: (f["cameras/cam1/color"].resize(2, axis=0), f["cameras/cam1/depth"].resize(2, axis=0),
                    f["cameras/cam1/stamp"].resize(2, axis=0)), r"different frame counts \(cam0: 3, cam1: 2\)"),
        (lambda f: (f["cameras/cam0"].__delitem__("depth"),
                    f["cameras/cam0"].create_dataset("depth", data=np.zeros((3, H, W), np.float32))),
         r"'/cameras/cam0/depth': has dtype float32, expected uint16"),
        (lambda f: (f["cameras/cam0"].__delitem__("color"),
                    f["cameras/cam0"].create_dataset("color", data=np.zeros((3, H, W), np.uint8))),
         r"'/cameras/cam0/color': has shape \(3, 12, 16\), expected \(N, 12, 16, 3\)"),
        (lambda f: f["cameras/cam0"].__delitem__("stamp"), r"'/cameras/cam0/stamp'.*missing"),
        (lambda f: f.__delitem__("cameras"), r"'/cameras'.*missing"),
        (lambda f: f["truth/blocks"].create_dataset("L9", data=np.zeros((2, 4, 4))), r"/truth/blocks/L9.*expected \(3, 4, 4\)"),
    ],
)
def test_broken_file_names_problem(tmp_path, mutate, pattern):
    path = _broken(tmp_path, mutate)
    with pytest.raises(ConfigError, match=pattern) as ei:
        RecordingReader(path)
    assert str(path) in str(ei.value)


def test_not_hdf5_and_missing(tmp_path):
    p = tmp_path / "x.h5"
    p.write_text("hello")
    with pytest.raises(ConfigError, match="not an HDF5 file"):
        RecordingReader(p)
    with pytest.raises(ConfigError, match="does not exist"):
        RecordingReader(tmp_path / "nope.h5")


def test_extra_groups_and_attrs_accepted(tmp_path):
    def mutate(f):
        f.attrs["operator"] = "someone"
        f.create_group("extras").create_dataset("imu", data=np.zeros((3, 6)))
        f["cameras/cam0"].attrs["serial"] = "123"
        f["cameras/cam0"].create_dataset("ir", data=np.zeros((3, 2, 2), np.uint8))

    with RecordingReader(_broken(tmp_path, mutate)) as r:
        assert len(r) == 3 and r.attrs["operator"] == "someone"
