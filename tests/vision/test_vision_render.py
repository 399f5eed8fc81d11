"""Synthetic camera: exact anti-aliased discs, determinism, degradations, distortion."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from smvs_cli.core.spatial import compact_to_matrix
from smvs_cli.vision.camera import camera_matrix
from smvs_cli.vision.pose import projected_discs
from smvs_cli.vision.render import RenderOptions, SyntheticCamera, render_target


def _weighted_centroid(img, level, u, v, half):
    r0, c0 = int(v) - half, int(u) - half
    w = level - img[r0 : r0 + 2 * half + 1, c0 : c0 + 2 * half + 1].astype(float)
    gy, gx = np.mgrid[0 : w.shape[0], 0 : w.shape[1]]
    return np.array([(gx * w).sum() / w.sum() + c0, (gy * w).sum() / w.sum() + r0]), w.sum()


def test_dots_are_exact_projected_ellipses(cam, tgt) -> None:
    opt = RenderOptions()
    T = compact_to_matrix([0.03, -0.02, 0.45, 0.45, -0.3, 0.2])
    img = SyntheticCamera(cam, tgt, opt).render_float(T)
    pts = np.asarray(tgt.points_m)
    ec, cp, areas = projected_discs(T, pts, tgt.dot_diameter_m / 2, camera_matrix(cam))
    for k in range(4):
        c, s = _weighted_centroid(img, opt.screen_level, ec[k][0], ec[k][1], half=40)
        contrast = opt.screen_level - opt.dot_level
        # the area centroid of the anti-aliased dot is the ellipse centre, not the projected
        # disc centre (they differ here by > 0.1 px)
        assert np.linalg.norm(c - ec[k]) < 0.005  # px
        assert np.linalg.norm(ec[k] - cp[k]) > 0.1  # px
        assert s / contrast == pytest.approx(areas[k], rel=2e-3)  # px^2


def test_projected_disc_against_a_fine_polygon() -> None:
    K = np.array([[710.1, 0, 310], [0, 709.8, 247], [0, 0, 1.0]])
    T = compact_to_matrix([0.05, -0.02, 0.4, 0.5, -0.3, 0.2])
    c, r = np.array([[0.085, 0.085, 0.0]]), 0.0125
    ec, _, area = projected_discs(T, c, r, K)
    ang = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
    P = (c[0] + r * np.stack([np.cos(ang), np.sin(ang), 0 * ang], -1)) @ T[:3, :3].T + T[:3, 3]
    uv = P @ K.T
    x, y = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y1 - x1 * y
    A = cr.sum() / 2
    np.testing.assert_allclose(
        ec[0], [((x + x1) * cr).sum() / (6 * A), ((y + y1) * cr).sum() / (6 * A)], atol=1e-6
    )
    assert area[0] == pytest.approx(abs(A), rel=1e-6)


def test_deterministic_for_a_seed(cam, tgt) -> None:
    T = compact_to_matrix([0, 0, 0.5, 0.1, 0, 0])
    opt = RenderOptions(noise_sigma=2.0)
    a = render_target(cam, tgt, T, opt, seed=7)
    b = render_target(cam, tgt, T, opt, seed=7)
    c = render_target(cam, tgt, T, opt, seed=8)
    assert a.dtype == np.uint8 and a.shape == (cam.height_px, cam.width_px)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    clean = render_target(cam, tgt, T, RenderOptions())
    noise = a.astype(float) - clean
    inner = noise[200:300, 250:370]  # screen only
    assert inner.std() == pytest.approx(2.0, rel=0.1)  # grey levels


def test_blur_keeps_centroids_and_brightness_scales(cam, tgt) -> None:
    T = compact_to_matrix([0.0, 0.0, 0.6, 0.2, 0.1, 0.0])
    sharp = SyntheticCamera(cam, tgt).render_float(T)
    blurred = SyntheticCamera(cam, tgt, RenderOptions(blur_sigma_px=1.5)).render_float(T)
    K = camera_matrix(cam)
    ec, _, _ = projected_discs(T, np.asarray(tgt.points_m), tgt.dot_diameter_m / 2, K)
    for k in range(4):
        c1, _ = _weighted_centroid(sharp, 210.0, ec[k][0], ec[k][1], half=30)
        c2, _ = _weighted_centroid(blurred, 210.0, ec[k][0], ec[k][1], half=30)
        assert np.linalg.norm(c1 - c2) < 0.01  # px
    assert np.abs(blurred - sharp).max() > 20  # grey levels: the blur did something
    bright = render_target(cam, tgt, T, RenderOptions(gain=1.5, offset=10))
    assert bright.max() == 255  # the screen saturates: 1.5 * 210 + 10 > 255
    assert bright.min() == 70  # grey levels: 1.5 * 40 + 10 inside the dots


def test_target_behind_the_camera_or_edge_on_is_not_drawn(cam, tgt) -> None:
    opt = RenderOptions()
    behind = render_target(cam, tgt, compact_to_matrix([0, 0, -0.5, 0, 0, 0]), opt)
    assert np.all(behind == opt.background_level)
    edge_on = render_target(cam, tgt, compact_to_matrix([0, 0, 0.5, np.pi / 2, 0, 0]), opt)
    assert np.all(edge_on == opt.background_level)


def test_distortion_moves_the_dots_as_opencv_projects_them(cam, tgt) -> None:
    import cv2

    dcam = dataclasses.replace(cam, distortion=(-0.25, 0.08, 0.001, -0.0005, 0.0))
    T = compact_to_matrix([0.0, 0.0, 0.45, 0.1, -0.1, 0.05])
    img = SyntheticCamera(dcam, tgt).render_float(T)
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    pts = np.asarray(tgt.points_m)
    dist_uv, _ = cv2.projectPoints(
        pts, rvec, T[:3, 3], camera_matrix(dcam), np.asarray(dcam.distortion)
    )
    pin_uv, _ = cv2.projectPoints(pts, rvec, T[:3, 3], camera_matrix(dcam), np.zeros(5))
    for k in range(4):
        c, _ = _weighted_centroid(img, 210.0, dist_uv[k, 0, 0], dist_uv[k, 0, 1], half=30)
        assert np.linalg.norm(c - dist_uv[k, 0]) < 0.3  # px: distorted ellipse, centre bias
        assert np.linalg.norm(c - pin_uv[k, 0]) > 2.0  # px: the distortion is really applied


def test_render_options_are_validated() -> None:
    with pytest.raises(ValueError):
        RenderOptions(noise_sigma=-1)
    with pytest.raises(ValueError):
        RenderOptions(supersample=0)


def test_light_polarity_swaps_the_screen_and_dot_levels(cam, tgt) -> None:
    """On the screen, light dots on a dark screen are S + D - the dark rendering (coverage c:
    S (1 - c) + D c against D (1 - c) + S c); off the screen the background is the same."""
    opt = RenderOptions()
    T = compact_to_matrix([0.01, 0.02, 0.5, 0.2, -0.1, 0.3])
    dark = SyntheticCamera(cam, tgt, opt).render_float(T)
    light_tgt = dataclasses.replace(tgt, polarity="light")
    light = SyntheticCamera(cam, light_tgt, opt).render_float(T)
    auto = SyntheticCamera(cam, dataclasses.replace(tgt, polarity="auto"), opt).render_float(T)
    assert np.array_equal(auto, dark)  # auto targets are drawn dark on light
    S, D, B = opt.screen_level, opt.dot_level, opt.background_level
    ec, _, areas = projected_discs(
        T, np.asarray(tgt.points_m), tgt.dot_diameter_m / 2, camera_matrix(cam)
    )
    vv, uu = np.mgrid[0 : cam.height_px, 0 : cam.width_px]
    near = np.zeros(dark.shape, bool)
    for (u, v), a in zip(ec, areas, strict=True):
        near |= np.hypot(uu - u, vv - v) < 1.5 * np.sqrt(a / np.pi)  # px: a dot and its rim
    assert near.sum() > 4 * 2 * 500  # px: four dots of ~18 px radius at 0.5 m
    # around the dots (on the screen): the mirror image, to rounding (grey levels)
    assert np.abs(dark[near] + light[near] - (S + D)).max() < 1e-9
    assert ((light[near] > D + 1.0) == (dark[near] < S - 1.0)).all()
    # the plain screen is dark where it was light, the background is left alone
    assert np.array_equal(dark == S, light == D)
    assert np.array_equal(dark == B, light == B)
    assert (dark == S).sum() > 0.25 * dark.size  # px: the screen fills much of the frame
