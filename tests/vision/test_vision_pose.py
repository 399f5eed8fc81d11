"""Pose estimation: exact points, warm start, reprojection loss, and the accuracy on rendered
frames of the Sec 11 camera and target (the issue's 1 mm / 2 mrad bound)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from vision_helpers import pose_errors, random_pose

from smvs_cli.core.spatial import compact_to_matrix
from smvs_cli.vision.pose import PoseEstimator, _square_order
from smvs_cli.vision.render import RenderOptions, SyntheticCamera
from smvs_cli.vision.tracking import TargetTracker


def test_ippe_square_order_of_the_shipped_targets(tgt) -> None:
    pts = np.asarray(tgt.points_m)
    order = _square_order(pts)
    assert order is not None
    h = 0.085
    np.testing.assert_allclose(pts[order], [[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    assert _square_order(pts * [1.0, 2.0, 1.0]) is None  # a rectangle: generic IPPE


def _cv_project(T, points_o, cam):
    """Image points (n, 2) px of ``points_o`` at pose T by cv2.projectPoints (the oracle)."""
    K = np.array([[cam.fx_px, 0, cam.u0_px], [0, cam.fy_px, cam.v0_px], [0, 0, 1.0]])
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    uv, _ = cv2.projectPoints(points_o, rvec, T[:3, 3], K, np.asarray(cam.distortion))
    return uv.reshape(-1, 2)


def _cv_pnp(uv, tgt, cam):
    """The pose (4x4) OpenCV's own iterative PnP finds for these image points."""
    K = np.array([[cam.fx_px, 0, cam.u0_px], [0, cam.fy_px, cam.v0_px], [0, 0, 1.0]])
    pts = np.asarray(tgt.points_m, dtype=float)
    ok, rvec, tvec = cv2.solvePnP(pts, uv, K, np.asarray(cam.distortion))
    assert ok
    rvec, tvec = cv2.solvePnPRefineLM(pts, uv, K, np.asarray(cam.distortion), rvec, tvec)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return T


def _ellipse_centres(T, tgt, cam, n_rim=64):
    """Oracle of what a centroid measures: the centre of each dot's image, from a conic fitted
    (numpy least squares) to n_rim points of the dot's rim projected by cv2.projectPoints."""
    r = 0.5 * tgt.dot_diameter_m
    a = np.linspace(0, 2 * np.pi, n_rim, endpoint=False)
    out = []
    for c in np.asarray(tgt.points_m, dtype=float):
        rim = c + r * np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
        uv = _cv_project(T, rim, cam)
        m, sc = uv.mean(axis=0), uv.std()
        x, y = ((uv - m) / sc).T  # normalised for a well-conditioned fit
        D = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1)
        A, B, C, Dx, Ey, _ = np.linalg.svd(D)[2][-1]  # A x^2 + B xy + C y^2 + D x + E y + F = 0
        centre = np.linalg.solve([[2 * A, B], [B, 2 * C]], [-Dx, -Ey])  # the gradient's zero
        out.append(m + sc * centre)
    return np.array(out)


def test_exact_points_give_the_exact_pose(cam, tgt) -> None:
    # the points from OpenCV's projection, not from the estimator's model
    est = PoseEstimator(cam, tgt, correct_ellipse_bias=False)
    pts = np.asarray(tgt.points_m, dtype=float)
    rng = np.random.default_rng(3)
    for _ in range(20):
        T = random_pose(rng, tilt_deg=40.0, roll_deg=170.0)
        res = est.estimate(_cv_project(T, pts, cam))
        assert res.ok
        dt, dr = pose_errors(res.cMo, T)
        assert dt < 1e-9 and dr < 1e-9  # m, rad
        assert res.reproj_px < 1e-6  # px


def test_warm_start_and_fallback(cam, tgt) -> None:
    est = PoseEstimator(cam, tgt)
    T = compact_to_matrix([0.01, 0.02, 0.5, 0.2, -0.1, 0.05])
    # what a detector measures: the centres of the dots' images (independent oracle above)
    ec = _ellipse_centres(T, tgt, cam)
    cold = est.estimate(ec)
    warm = est.estimate(ec, previous=compact_to_matrix([0.012, 0.018, 0.51, 0.21, -0.1, 0.04]))
    bad_guess = est.estimate(ec, previous=compact_to_matrix([0.3, -0.2, 2.0, 2.5, 1.0, 3.0]))
    for r in (cold, warm, bad_guess):
        assert r.ok
        dt, dr = pose_errors(r.cMo, T)
        assert dt < 1e-7 and dr < 1e-6  # m, rad: the bias correction inverts the ellipse shift
    # taken as projections of the dots' centres, the same points give a biased pose: OpenCV's
    # PnP and the estimator without the correction agree on it
    raw = PoseEstimator(cam, tgt, correct_ellipse_bias=False).estimate(ec)
    biased = _cv_pnp(ec, tgt, cam)
    assert pose_errors(biased, T)[1] > 5e-5  # rad
    dt, dr = pose_errors(raw.cMo, biased)
    assert dt < 1e-9 and dr < 1e-8  # m, rad


def test_a_displaced_point_is_a_loss(cam, tgt) -> None:
    est = PoseEstimator(cam, tgt, max_reproj_px=0.5)
    T = compact_to_matrix([0.0, 0.0, 0.5, 0.1, 0.1, 0.0])
    uv = est.project(T)
    uv[2] += [3.0, -2.0]  # px
    res = est.estimate(uv)
    assert not res.ok and "reprojection" in res.reason
    assert res.reproj_px > 0.5
    with pytest.raises(ValueError):
        est.estimate(uv[:3])
    assert not est.estimate(np.full((4, 2), np.nan)).ok


def test_accuracy_on_rendered_frames(cam, tgt) -> None:
    """Seeded poses: 0.4-0.7 m, tilt up to 30 deg, roll +-30 deg, noise sigma 2 grey levels.
    Every pose within 1 mm and 2 mrad (the distribution is in smvs_cli/vision/README.md)."""
    rng = np.random.default_rng(20181)
    camera = SyntheticCamera(cam, tgt, RenderOptions(noise_sigma=2.0), seed=11)
    errs = []
    for _ in range(40):
        T = random_pose(rng)
        tracker = TargetTracker(cam, tgt)
        res = tracker.process(camera.render(T))
        assert res.ok, res.reason
        errs.append(pose_errors(res.cMo, T))
    e = np.array(errs)
    assert e[:, 0].max() < 1e-3  # m
    assert e[:, 1].max() < 2e-3  # rad


def test_low_contrast_and_strong_noise_stay_accurate(cam, tgt) -> None:
    """Half the exposure and noise sigma 4: the background-ring check adapts to the noise."""
    rng = np.random.default_rng(8)
    camera = SyntheticCamera(cam, tgt, RenderOptions(noise_sigma=4.0, gain=0.5), seed=13)
    for _ in range(10):
        T = random_pose(rng, z_range=(0.45, 0.6))
        res = TargetTracker(cam, tgt).process(camera.render(T))
        assert res.ok, res.reason
        dt, dr = pose_errors(res.cMo, T)
        assert dt < 1e-3 and dr < 2e-3  # m, rad


def test_accuracy_study_reports_the_distribution(cam, tgt) -> None:
    from smvs_cli.vision.accuracy import accuracy_study, main

    out = accuracy_study(cam, tgt, n_poses=6, seed=1)
    assert out["lost_in_view"] == 0
    assert out["translation_mm"]["max"] < 1.0  # mm
    assert out["rotation_mrad"]["max"] < 2.0  # mrad
    assert sum(b["n"] for b in out["by_depth"].values()) == 6
    assert main(["--poses", "2", "--seed", "3"]) == 0


@pytest.mark.slow
def test_accuracy_with_lens_distortion(cam, tgt) -> None:
    """With OpenCV distortion the dots' images are predicted through the distortion too."""
    import dataclasses

    from smvs_cli.vision.pose import disc_images, disc_images_distorted

    dcam = dataclasses.replace(cam, distortion=(-0.25, 0.08, 0.001, -0.0005, 0.0))
    rng = np.random.default_rng(7)
    camera = SyntheticCamera(dcam, tgt, RenderOptions(noise_sigma=2.0), seed=12)
    for _ in range(12):
        T = random_pose(rng, z_range=(0.45, 0.7))
        res = TargetTracker(dcam, tgt).process(camera.render(T))
        assert res.ok, res.reason
        dt, dr = pose_errors(res.cMo, T)
        assert dt < 1e-3 and dr < 2e-3  # m, rad
    # the polygon model equals the exact conic one without distortion
    K, pts = PoseEstimator(cam, tgt).K, np.asarray(tgt.points_m)
    a = disc_images(T, pts, 0.0125, K)
    b = disc_images_distorted(T, pts, 0.0125, K, np.zeros(5))
    np.testing.assert_allclose(a.centers, b.centers, atol=1e-3)  # px
    np.testing.assert_allclose(a.areas, b.areas, rtol=1e-3)  # px^2
