"""Loss is reported, never a wrong pose: a dot outside the image, an occluded dot, an extra dark
blob, a blank or saturated frame, an ambiguous order."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from vision_helpers import pose_errors

from smvs_cli.core.spatial import compact_to_matrix
from smvs_cli.vision.render import RenderOptions, SyntheticCamera
from smvs_cli.vision.tracking import FrameResult, TargetTracker

NOISE = RenderOptions(noise_sigma=2.0)
BASE = [0.0, 0.0, 0.5, 0.1, -0.05, 0.02]  # target in the camera frame, compact (m, rad)


@pytest.fixture
def camera(cam, tgt) -> SyntheticCamera:
    return SyntheticCamera(cam, tgt, NOISE, seed=5)


def assert_right_or_lost(res: FrameResult, T: np.ndarray) -> None:
    """The invariant: a pose reported ok is the true pose."""
    if res.ok:
        dt, dr = pose_errors(res.cMo, T)
        assert dt < 1e-3 and dr < 2e-3, (
            f"wrong pose reported ok: {dt * 1e3:.2f} mm, {dr * 1e3:.2f} mrad"
        )


def _tracking(cam, tgt, camera, T) -> TargetTracker:
    tr = TargetTracker(cam, tgt)
    assert tr.process(camera.render(T)).ok
    return tr


def _margins_px(cam, tgt, T, tracker) -> np.ndarray:
    """Distance of each dot's outer edge to the image border (negative: cut or outside)."""
    uv = tracker.pose.project(T)
    r = 0.5 * tgt.dot_diameter_m * cam.fx_px / T[2, 3]
    return (
        np.minimum.reduce(
            [uv[:, 0], cam.width_px - 1 - uv[:, 0], uv[:, 1], cam.height_px - 1 - uv[:, 1]]
        )
        - r
    )


@pytest.mark.parametrize("mode", ["full", "tracking"])
def test_dot_leaving_the_image(cam, tgt, camera, mode) -> None:
    # rolled so that the dots leave one by one, moving right and down
    tr = TargetTracker(cam, tgt)
    seen_lost = seen_ok = 0
    for x in np.linspace(0.0, 0.2, 26):  # m
        T = compact_to_matrix([x, 0.6 * x, 0.5, 0.1, -0.05, 0.35])
        if mode == "full":
            tr = TargetTracker(cam, tgt)
        res = tr.process(camera.render(T))
        assert_right_or_lost(res, T)
        m = _margins_px(cam, tgt, T, tr)
        if m.min() < 0.5:  # px: some dot is cut by the border or outside
            assert not res.ok
            seen_lost += 1
        elif m.min() > 3 and (mode == "full" or seen_lost == 0):
            assert res.ok, res.reason
            seen_ok += 1
    assert seen_lost >= 5 and seen_ok >= 5


@pytest.mark.parametrize("mode", ["full", "tracking"])
@pytest.mark.parametrize(
    "occluder",
    [
        "whole dot, grey",
        "left half, screen-light",
        "left half, black, larger",
        "a quarter, grey",
        "beside the dot, grey",
    ],
)
def test_occluded_dot(cam, tgt, camera, mode, occluder) -> None:
    T = compact_to_matrix(BASE)
    tr = _tracking(cam, tgt, camera, T) if mode == "tracking" else TargetTracker(cam, tgt)
    img = camera.render(T)
    u, v = tr.pose.project(T)[1]
    r = 0.5 * tgt.dot_diameter_m * cam.fx_px / T[2, 3] + 2  # px, dot radius plus the rim
    if occluder == "whole dot, grey":
        cv2.rectangle(
            img, (int(u - r - 6), int(v - r - 6)), (int(u + r + 6), int(v + r + 6)), 150, -1
        )
    elif occluder == "left half, screen-light":
        cv2.rectangle(img, (int(u - r - 6), int(v - r - 6)), (int(u), int(v + r + 6)), 210, -1)
    elif occluder == "left half, black, larger":
        cv2.rectangle(img, (int(u - 3 * r), int(v - 3 * r)), (int(u), int(v + 3 * r)), 20, -1)
    else:
        cv2.rectangle(
            img, (int(u - r - 6), int(v - r - 6)), (int(u - 0.4 * r), int(v + r + 6)), 150, -1
        )
    res = tr.process(img)
    assert not res.ok
    assert res.reason


def test_extra_dark_blob_near_the_target(cam, tgt, camera) -> None:
    T = compact_to_matrix(BASE)
    img = camera.render(T)
    uv = TargetTracker(cam, tgt).pose.project(T)
    r = int(0.5 * tgt.dot_diameter_m * cam.fx_px / T[2, 3])
    # full search: a fifth dot-like blob beside the square (clear of the dots) is not one of
    # the markers: the target's geometry chooses the four, the pose is right
    extra = img.copy()
    cv2.circle(extra, (int(uv[1, 0] + 60), int(uv[1, 1])), r, 40, -1, cv2.LINE_AA)
    res = TargetTracker(cam, tgt).process(extra)
    assert res.ok and res.full_search
    assert_right_or_lost(res, T)
    # tracking: a blob inside a dot's search window is ambiguous
    tr = _tracking(cam, tgt, camera, T)
    near = camera.render(T)
    cv2.circle(near, (int(uv[2, 0] + 2.2 * r), int(uv[2, 1] + 0.5 * r)), r, 40, -1, cv2.LINE_AA)
    res = tr.process(near)
    assert not res.ok and "ambiguous" in res.reason
    # and the next frame's full search still sees five: lost again, not a wrong set
    assert not tr.process(near).ok
    # tracking: a blob outside every window (the square's centre) is ignored, pose right
    tr = _tracking(cam, tgt, camera, T)
    inside = camera.render(T)
    c = uv.mean(axis=0)
    cv2.circle(inside, (int(c[0]), int(c[1])), r, 40, -1, cv2.LINE_AA)
    res = tr.process(inside)
    assert res.ok
    assert_right_or_lost(res, T)


@pytest.mark.parametrize("mode", ["full", "tracking"])
def test_blank_and_saturated_frames(cam, tgt, camera, mode) -> None:
    T = compact_to_matrix(BASE)
    rng = np.random.default_rng(1)
    h, w = cam.height_px, cam.width_px
    frames = {
        "black": np.zeros((h, w), np.uint8),
        "grey+noise": np.clip(128 + rng.normal(0, 2, (h, w)), 0, 255).astype(np.uint8),
        "white": np.full((h, w), 255, np.uint8),
        "overexposed": SyntheticCamera(cam, tgt, RenderOptions(noise_sigma=2.0, gain=8.0)).render(
            T
        ),
    }
    assert frames["overexposed"].min() == 255
    for name, img in frames.items():
        tr = _tracking(cam, tgt, camera, T) if mode == "tracking" else TargetTracker(cam, tgt)
        res = tr.process(img)
        assert not res.ok, name
        assert res.cMo is None


def test_order_convention_and_its_ambiguity(cam, tgt, camera) -> None:
    for roll_deg in (-30.0, 0.0, 30.0):
        T = compact_to_matrix([0.0, 0.0, 0.5, 0.1, -0.1, np.radians(roll_deg)])
        res = TargetTracker(cam, tgt).process(camera.render(T))
        assert res.ok
        assert_right_or_lost(res, T)
    T45 = compact_to_matrix([0.0, 0.0, 0.5, 0.0, 0.0, np.radians(44.0)])
    res = TargetTracker(cam, tgt).process(camera.render(T45))
    assert not res.ok and "ambiguous order" in res.reason
    # with a pose guess the order comes from it, at any roll
    T80 = compact_to_matrix([0.0, 0.0, 0.5, 0.1, 0.0, np.radians(80.0)])
    guess = compact_to_matrix([0.0, 0.0, 0.5, 0.0, 0.0, np.radians(70.0)])
    res = TargetTracker(cam, tgt).process(camera.render(T80), pose_guess=guess)
    assert res.ok
    assert_right_or_lost(res, T80)


def test_tracking_keeps_the_order_through_a_large_roll(cam, tgt, camera) -> None:
    tr = TargetTracker(cam, tgt)
    for roll in np.radians(np.arange(0.0, 181.0, 4.0)):
        T = compact_to_matrix([0.0, 0.0, 0.5, 0.1, 0.0, roll])
        res = tr.process(camera.render(T))
        assert res.ok, res.reason
        assert_right_or_lost(res, T)
    assert tr.full_searches == 1
    # a short loss at 180 deg of roll: the reacquisition takes the order from the last pose
    assert not tr.process(np.zeros((cam.height_px, cam.width_px), np.uint8)).ok
    res = tr.process(camera.render(T))
    assert res.ok and res.full_search
    assert_right_or_lost(res, T)
