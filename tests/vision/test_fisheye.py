"""The fisheye (equidistant, cv2.fisheye) lens at the pixel level: render, detect, pose."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from smvs_cli.cli.main import app
from smvs_cli.config import load_camera
from smvs_cli.core.spatial import compact_to_matrix, inv_se3, thetau_from_rotation
from smvs_cli.vision.calibrate import write_camera_file
from smvs_cli.vision.camera import normalize_points, project_points
from smvs_cli.vision.render import RenderOptions, SyntheticCamera
from smvs_cli.vision.tracking import TargetTracker

D4 = (0.05, -0.02, 0.01, -0.003)


@pytest.fixture(scope="module")
def fisheye(cam):
    """A wide-angle camera: 420 px focal length on 640x480 (about 75 x 60 deg of view)."""
    return dataclasses.replace(
        cam,
        fx_px=420.0,
        fy_px=419.0,
        u0_px=321.0,
        v0_px=238.0,
        distortion=D4,
        distortion_model="equidistant",
    )


def _poses(n, seed):
    rng = np.random.default_rng(seed)
    return [
        [
            rng.uniform(-0.1, 0.1),
            rng.uniform(-0.07, 0.07),
            rng.uniform(0.35, 0.5),
            *rng.uniform(-0.4, 0.4, 3),
        ]
        for _ in range(n)
    ]


def _err(cMo, T):
    d = inv_se3(cMo) @ T
    return np.linalg.norm(d[:3, 3]) * 1e3, np.linalg.norm(thetau_from_rotation(d[:3, :3])) * 1e3


def test_projection_and_back_projection_agree(fisheye) -> None:
    K = np.array([[420.0, 0, 321], [0, 419, 238], [0, 0, 1]])
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-0.8, 0.8, (500, 2)), np.ones(500)])
    uv = project_points(P, np.zeros(3), np.zeros(3), K, np.array(D4), fisheye=True)
    assert np.abs(normalize_points(uv, K, np.array(D4), True) - P[:, :2]).max() < 1e-9
    # the equidistant image of a point at 38.7 deg off axis (x/z = 0.8) is r = f theta(1 + ...)
    th = np.arctan(0.8)
    r = 420.0 * th * (1 + sum(k * th ** (2 * i + 2) for i, k in enumerate(D4)))
    pinhole = project_points(np.array([[0.8, 0, 1]]), np.zeros(3), np.zeros(3), K, np.zeros(5))
    fe = project_points(np.array([[0.8, 0, 1]]), np.zeros(3), np.zeros(3), K, np.array(D4), True)
    assert fe[0, 0] - 321 == pytest.approx(r, abs=1e-9)  # px
    assert pinhole[0, 0] - fe[0, 0] > 40  # px: the two models differ by tens of px there


def test_render_detect_pose_with_a_fisheye_lens(fisheye, tgt) -> None:
    sc = SyntheticCamera(fisheye, tgt, RenderOptions(noise_sigma=2.0), seed=0)
    as_plumb_bob = dataclasses.replace(fisheye, distortion=(*D4, 0.0), distortion_model="plumb_bob")
    for pose in _poses(8, 0):
        T = compact_to_matrix(pose)
        img = sc.render(T)
        res = TargetTracker(fisheye, tgt).process(img)
        assert res.ok, res.reason
        mm, mrad = _err(res.cMo, T)
        assert mm < 0.2 and mrad < 1.0  # mm, mrad (measured worst: 0.04 mm, 0.4 mrad)
        assert res.reproj_px < 0.05  # px
        # the same coefficients read as plumb-bob: lost, or off by more than a millimetre
        wrong = TargetTracker(as_plumb_bob, tgt).process(img)
        assert not wrong.ok or _err(wrong.cMo, T)[0] > 1.0  # mm


def test_cli_with_a_fisheye_calibration_file(fisheye, tmp_path) -> None:
    calib = write_camera_file(tmp_path / "fisheye.yml", fisheye)
    fs = cv2.FileStorage(str(calib), cv2.FILE_STORAGE_READ)
    assert int(fs.getNode("fisheye_model").real()) == 1
    fs.release()
    assert load_camera(calib).distortion_model == "equidistant"
    runner = CliRunner()
    png = tmp_path / "f.png"
    pose = [0.06, -0.04, 0.42, 0.3, -0.2, 0.1]
    res = runner.invoke(
        app,
        [
            "vision",
            "render",
            "--target-pose",
            *map(str, pose),
            "--out",
            str(png),
            "--camera",
            str(calib),
            "--noise",
            "2",
            "--seed",
            "1",
        ],
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["vision", "detect", str(png), "--camera", str(calib), "--json"])
    assert res.exit_code == 0, res.output
    (row,) = json.loads(res.stdout)
    assert row["status"] == "ok"
    np.testing.assert_allclose(row["pose"][:3], pose[:3], atol=2e-4)  # m
    np.testing.assert_allclose(row["pose"][3:], pose[3:], atol=1e-3)  # rad
