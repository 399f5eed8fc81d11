"""Camera sources and intrinsics: image folders, video files, webcams, OpenCV calibration files."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from smvs_cli.config import ConfigError
from smvs_cli.core.spatial import compact_to_matrix
from smvs_cli.vision.camera import load_intrinsics, load_opencv_calibration
from smvs_cli.vision.render import RenderOptions, SyntheticCamera
from smvs_cli.vision.sources import (
    ImageFilesSource,
    VideoFileSource,
    WebcamSource,
    open_source,
    read_image,
)


def _frames(cam, tgt, n):
    sc = SyntheticCamera(cam, tgt, RenderOptions(noise_sigma=2.0), seed=1)
    return [sc.render(compact_to_matrix([0.002 * k, 0, 0.5, 0.1, 0, 0])) for k in range(n)]


def test_folder_and_video_sources(tmp_path, cam, tgt) -> None:
    frames = _frames(cam, tgt, 4)
    folder = tmp_path / "imgs"
    folder.mkdir()
    for k, f in enumerate(frames):
        cv2.imwrite(str(folder / f"f{k:03d}.png"), f)
    (folder / "notes.txt").write_text("not an image")
    src = open_source(folder, cam)
    assert isinstance(src, ImageFilesSource)
    got = list(src)
    assert [g.index for g in got] == [0, 1, 2, 3]
    assert all(np.array_equal(g.image, f) for g, f in zip(got, frames, strict=True))
    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(
        str(video), cv2.VideoWriter.fourcc(*"FFV1"), 10, (cam.width_px, cam.height_px), False
    )
    assert w.isOpened()
    for f in frames:
        w.write(f)
    w.release()
    with open_source(video, cam) as vsrc:
        assert isinstance(vsrc, VideoFileSource)
        vid = list(vsrc)
    assert len(vid) == 4
    assert vid[1].t_s == pytest.approx(0.1)
    assert np.array_equal(vid[2].image, frames[2])  # FFV1 is lossless


def test_bad_sources(tmp_path, cam) -> None:
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"this is no png")
    with pytest.raises(OSError, match="cannot read the image"):
        read_image(bad)
    with pytest.raises(OSError, match="no such image"):
        read_image(tmp_path / "missing.png")
    with pytest.raises(OSError, match="does not open"):
        WebcamSource(97, cam)
    with pytest.raises(OSError, match="does not open"):
        open_source("webcam:97", cam)
    with pytest.raises(ValueError, match="integer"):
        open_source("webcam:x", cam)
    (tmp_path / "empty").mkdir()
    with pytest.raises(OSError, match="no image files"):
        open_source(tmp_path / "empty", cam)
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((100, 120), np.uint8))
    with pytest.raises(ValueError, match="120x100"):
        list(open_source(small, cam))
    broken = tmp_path / "broken.avi"
    broken.write_bytes(b"\x00" * 100)
    with pytest.raises(OSError, match="cannot open the video"):
        VideoFileSource(broken, cam)


CALIB_YAML = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 710.1, 0., 310., 0., 709.8, 247., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.1, 0.02, 0., 0., 0. ]
"""


def test_opencv_calibration_yaml_and_xml(tmp_path) -> None:
    y = tmp_path / "calib.yml"
    y.write_text(CALIB_YAML)
    c = load_intrinsics(y)
    assert (c.fx_px, c.fy_px, c.u0_px, c.v0_px) == (710.1, 709.8, 310.0, 247.0)
    assert (c.width_px, c.height_px) == (640, 480)
    assert c.distortion == pytest.approx((-0.1, 0.02, 0.0, 0.0, 0.0))
    x = tmp_path / "calib.xml"
    fs = cv2.FileStorage(str(x), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.array([[600.0, 0, 320], [0, 601.0, 240], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.zeros((5, 1)))
    fs.release()
    c = load_intrinsics(x)
    assert (c.fx_px, c.fy_px, c.width_px, c.height_px) == (600.0, 601.0, 641, 481)
    # our own YAML and shipped names still load through the same function
    assert load_intrinsics("webcam").fx_px == 710.1


@pytest.mark.parametrize(
    ("rows", "cols", "data", "match"),
    [
        (2, 3, "[1, 0, 310, 0, 1, 247]", "camera_matrix: expected a 3x3 matrix, got 2x3"),
        (3, 3, "[0, 0, 310, 0, 700, 247, 0, 0, 1]", "focal lengths"),
    ],
)
def test_calibration_with_the_wrong_shape(tmp_path, rows, cols, data, match) -> None:
    p = tmp_path / "bad.yml"
    p.write_text(
        CALIB_YAML.replace("rows: 3\n   cols: 3", f"rows: {rows}\n   cols: {cols}").replace(
            "[ 710.1, 0., 310., 0., 709.8, 247., 0., 0., 1. ]", data
        )
    )
    with pytest.raises(ConfigError, match=match):
        load_opencv_calibration(p)


def test_calibration_distortion_shape_and_garbage(tmp_path) -> None:
    p = tmp_path / "bad.yml"
    p.write_text(
        CALIB_YAML.replace("rows: 1\n   cols: 5", "rows: 1\n   cols: 3").replace(
            "[ -0.1, 0.02, 0., 0., 0. ]", "[1, 2, 3]"
        )
    )
    with pytest.raises(ConfigError, match="distortion_coefficients"):
        load_intrinsics(p)
    g = tmp_path / "garbage.xml"
    g.write_text("<opencv_storage><camera_matrix>oops")
    with pytest.raises(ConfigError, match=r"garbage\.xml"):
        load_intrinsics(g)
