"""Clutter near the target (the tracker with the marker selection wired in): distractors of the
dots' size, a cable beside two dots, light dots on a dark screen, re-acquisition; and the
failure looked for: a distractor taken for a marker (a wrong pose reported ok)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from vision_helpers import pose_errors, random_pose

from smvs_cli.core.spatial import compact_to_matrix
from smvs_cli.vision.camera import camera_matrix
from smvs_cli.vision.render import RenderOptions, SyntheticCamera
from smvs_cli.vision.tracking import TargetTracker

NOISE = RenderOptions(noise_sigma=2.0)
BASE = [0.01, -0.01, 0.5, 0.12, -0.08, 0.05]  # target in the camera frame, compact (m, rad)
RIGHT_M, RIGHT_RAD = 1e-3, 2e-3  # m, rad: a pose reported ok is within these of the truth
MATCH_PX = 1.5  # px: a reported dot this close to a marker's projected centre is that marker


def true_uv(cam, tgt, T) -> np.ndarray:
    """The markers' centres projected by OpenCV (4, 2) px: the oracle of which blobs are the
    markers (the ellipse centre differs from it by well under MATCH_PX at these poses)."""
    R, t = T[:3, :3], T[:3, 3]
    uv, _ = cv2.projectPoints(
        np.asarray(tgt.points_m, float), cv2.Rodrigues(R)[0], t, camera_matrix(cam), np.zeros(5)
    )
    return uv.reshape(-1, 2)


def radius_px(cam, tgt, T) -> float:
    return 0.5 * tgt.dot_diameter_m * cam.fx_px / T[2, 3]  # px, at the target's depth


def assert_true_markers(res, cam, tgt, T) -> None:
    """Found, with the right pose and each reported dot on its own marker."""
    assert res.ok, res.reason
    dt, dr = pose_errors(res.cMo, T)
    assert dt < RIGHT_M and dr < RIGHT_RAD, f"{dt * 1e3:.3f} mm, {dr * 1e3:.3f} mrad"
    assert np.hypot(*(res.points_px - true_uv(cam, tgt, T)).T).max() < MATCH_PX


def disc(img: np.ndarray, u: float, v: float, r: float, level: int = 40) -> None:
    """A dark disc of radius r px at (u, v), anti-aliased, 1/16 px positions."""
    s = 16
    cv2.circle(img, (round(u * s), round(v * s)), round(r * s), level, -1, cv2.LINE_AA, 4)


def test_a_distractor_of_the_dots_size_on_the_screen_is_not_a_marker(cam, tgt) -> None:
    T = compact_to_matrix(BASE)
    uv = true_uv(cam, tgt, T)
    r = radius_px(cam, tgt, T)
    c = uv.mean(axis=0)
    cases = {
        "in the square": [(c[0], c[1])],
        "beside dot 2": [(uv[1, 0] + 60.0, uv[1, 1] + 10.0)],
        "three": [(c[0] - 40.0, c[1] + 20.0), (uv[3, 0] - 55.0, uv[3, 1]), (c[0], uv[0, 1] - 50)],
    }
    for name, where in cases.items():
        img = SyntheticCamera(cam, tgt, NOISE, seed=3).render(T)
        for u, v in where:
            disc(img, u, v, r)
        tr = TargetTracker(cam, tgt)
        res = tr.process(img)
        assert res.full_search, name
        assert_true_markers(res, cam, tgt, T)
        # and the next frame: tracked in the windows when the distractor is outside all of
        # them; one inside a window makes it ambiguous there, and the same frame is searched
        # again in full (a re-search), with the same choice
        nxt = tr.process(img)
        assert nxt.full_search == (name != "in the square"), name
        assert tr.researches == int(name != "in the square"), name
        assert_true_markers(nxt, cam, tgt, T)


def test_a_cable_beside_two_dots_does_not_veto_them(cam, tgt) -> None:
    # the issue's frame: a dark band 12 px wide about 15 px below the two lower dots' edges
    T = compact_to_matrix([0.0, 0.0, 0.5, 0.05, 0.0, 0.0])
    uv = true_uv(cam, tgt, T)
    r = radius_px(cam, tgt, T)
    for gap in (12.0, 15.0, 25.0):  # px, from the dots' lower edges to the band's upper edge
        img = SyntheticCamera(cam, tgt, NOISE, seed=4).render(T)
        y = float(max(uv[2, 1], uv[3, 1])) + r + gap + 6.0  # the band's centre line
        s = 16
        cv2.line(img, (0, round(y * s)), (cam.width_px * s, round((y + 30) * s)), 25, 12,
                 cv2.LINE_AA, 4)  # fmt: skip
        res = TargetTracker(cam, tgt).process(img)
        assert_true_markers(res, cam, tgt, T)


def test_a_cable_over_a_dot_is_still_a_loss(cam, tgt) -> None:
    """A band across a dot's edge (it touches and hides part of it): lost, not a pose."""
    T = compact_to_matrix([0.0, 0.0, 0.5, 0.05, 0.0, 0.0])
    uv = true_uv(cam, tgt, T)
    r = radius_px(cam, tgt, T)
    for depth in (0.2, 0.4):  # of the radius: how far the band's edge reaches into the dot
        img = SyntheticCamera(cam, tgt, NOISE, seed=4).render(T)
        y = float(uv[3, 1]) + r * (1.0 - depth) + 6.0
        s = 16
        cv2.line(img, (0, round(y * s)), (cam.width_px * s, round(y * s)), 25, 12, cv2.LINE_AA, 4)
        res = TargetTracker(cam, tgt).process(img)
        assert not res.ok and res.cMo is None


@pytest.mark.parametrize("polarity", ["light", "auto"])
def test_light_dots_on_a_dark_screen(cam, tgt, polarity) -> None:
    light = dataclasses.replace(tgt, polarity="light")  # the renderer draws them light
    cam_r = SyntheticCamera(cam, light, NOISE, seed=6)
    rng = np.random.default_rng(11)
    tr = TargetTracker(cam, dataclasses.replace(tgt, polarity=polarity))
    T = compact_to_matrix(BASE)
    img = cam_r.render(T)
    # the frame is light on dark: around a marker's centre brighter than the screen
    u, v = np.rint(true_uv(cam, tgt, T)[0]).astype(int)
    assert int(img[v, u]) > int(np.median(img)) + 100  # grey levels
    assert_true_markers(tr.process(img), cam, tgt, T)
    assert tr.dots.active_polarity == "light"  # auto: decided by the first detection, kept
    for _ in range(5):  # tracked, small motions
        T = T @ compact_to_matrix([*rng.uniform(-2e-3, 2e-3, 3), *rng.uniform(-5e-3, 5e-3, 3)])
        res = tr.process(cam_r.render(T))
        assert not res.full_search
        assert_true_markers(res, cam, tgt, T)
    # with a distractor (light, on the dark screen) on a first detection
    img = cam_r.render(T)
    c = true_uv(cam, tgt, T).mean(axis=0)
    disc(img, c[0], c[1], radius_px(cam, tgt, T), level=210)
    assert_true_markers(TargetTracker(cam, light).process(img), cam, tgt, T)
    # the dark target does not see them: lost, not a pose
    assert TargetTracker(cam, tgt).process(img).cMo is None


def test_auto_keeps_dark_once_decided(cam, tgt) -> None:
    T = compact_to_matrix(BASE)
    tr = TargetTracker(cam, dataclasses.replace(tgt, polarity="auto"))
    assert_true_markers(tr.process(SyntheticCamera(cam, tgt, NOISE, seed=7).render(T)), cam, tgt, T)
    assert tr.dots.active_polarity == "dark"
    light_img = SyntheticCamera(cam, dataclasses.replace(tgt, polarity="light"), NOISE).render(T)
    tr.reset()
    res = tr.process(light_img)  # polarity kept: the light frame is not looked at inverted
    assert not res.ok and "light dots" not in res.reason


def test_reacquired_among_distractors_after_an_occlusion(cam, tgt) -> None:
    T = compact_to_matrix(BASE)
    cam_r = SyntheticCamera(cam, tgt, NOISE, seed=8)
    uv = true_uv(cam, tgt, T)
    r = radius_px(cam, tgt, T)
    tr = TargetTracker(cam, tgt)
    assert tr.process(cam_r.render(T)).ok
    hidden = cam_r.render(T)
    cv2.rectangle(hidden, (int(uv[2, 0] - 2 * r), int(uv[2, 1] - 2 * r)),
                  (int(uv[2, 0] + 2 * r), int(uv[2, 1] + 2 * r)), 210, -1)  # fmt: skip
    assert not tr.process(hidden).ok
    back = cam_r.render(T)
    c = uv.mean(axis=0)
    disc(back, c[0] + 10, c[1] - 5, r)
    disc(back, uv[0, 0] - 70, uv[0, 1] + 15, r)
    res = tr.process(back)
    assert res.full_search
    assert_true_markers(res, cam, tgt, T)


def test_no_distractor_taken_for_a_marker_on_frames_where_nothing_touches_a_dot(cam, tgt):
    """The failure looked for: over random poses of the accuracy study's range with 1-3 dark
    discs of the dots' size (0.8-1.25 radii) on the screen, none within 2 px of a dot's edge
    ring (the full search's clearance), no pose is wrong and every reported dot is a marker; and
    with one marker hidden and a disc of its size 15-40 px from its place, never a pose."""
    rng = np.random.default_rng(2024)
    found = clear = 0
    for k in range(60):
        T = random_pose(rng)
        uv = true_uv(cam, tgt, T)
        r = radius_px(cam, tgt, T)
        m = 2.0 * r
        if not ((uv - m).min() > 0 and (uv[:, 0] + m).max() < cam.width_px - 1
                and (uv[:, 1] + m).max() < cam.height_px - 1):  # fmt: skip
            continue
        img = SyntheticCamera(cam, tgt, NOISE, seed=k).render(T)
        lo, hi = uv.min(axis=0) - 3 * r, uv.max(axis=0) + 3 * r
        placed = 0
        for _ in range(200):
            if placed == int(rng.integers(1, 4)):
                break
            u, v = rng.uniform(lo, hi)
            rd = r * rng.uniform(0.8, 1.25)
            # clear of every dot: beyond its edge + the weight mask and ring (4 + 3 px) + 2 px
            if np.hypot(uv[:, 0] - u, uv[:, 1] - v).min() < r + rd + 9.0:
                continue
            if not (rd + 2 < u < cam.width_px - rd - 2 and rd + 2 < v < cam.height_px - rd - 2):
                continue
            disc(img, u, v, rd, int(rng.integers(30, 60)))
            placed += 1
        clear += 1
        res = TargetTracker(cam, tgt).process(img)
        if res.ok:
            found += 1
            assert_true_markers(res, cam, tgt, T)
        # a marker hidden (painted with the screen's level) and a disc of its size near it
        j, phi, d = int(rng.integers(4)), rng.uniform(0, 2 * np.pi), rng.uniform(15, 40)
        hid = SyntheticCamera(cam, tgt, NOISE, seed=k).render(T)
        disc(hid, uv[j, 0], uv[j, 1], r + 3.0, 210)
        disc(hid, uv[j, 0] + d * np.cos(phi), uv[j, 1] + d * np.sin(phi), r)
        bad = TargetTracker(cam, tgt).process(hid)
        assert bad.cMo is None, (k, d, bad.reason)
    assert clear >= 40  # frames with the target in view
    assert found >= 0.9 * clear  # the selection finds the target on nearly all of them
