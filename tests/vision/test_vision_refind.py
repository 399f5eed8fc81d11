"""A lost frame is not a lost target: windows that miss after a fast motion, the same frame
searched again in full, ordered by the last good pose."""

from __future__ import annotations

import numpy as np
from vision_helpers import pose_errors

from smvs_cli.core.spatial import compact_to_matrix
from smvs_cli.vision.dots import DotTracker
from smvs_cli.vision.render import SyntheticCamera
from smvs_cli.vision.tracking import TargetTracker

# rolled 40 deg about the optical axis: beyond the order convention's +-35 deg, so only a
# search ordered by a pose guess can name the dots
ROLL = np.radians(40.0)


def _poses(jump_m: float) -> list[np.ndarray]:
    """Target poses in the camera frame: still, a 1 mm step, then a jump of ``jump_m`` in x."""
    xs = (0.0, 0.001, 0.001 + jump_m)
    return [compact_to_matrix([x, 0.0, 0.5, 0.0, 0.0, ROLL]) for x in xs]


def test_dots_that_leave_their_windows_are_found_again_in_the_same_frame(cam, tgt) -> None:
    render = SyntheticCamera(cam, tgt, seed=0).render
    poses = _poses(0.03)  # 0.03 m at 0.5 m: about 43 px at fx = 710 px, beyond the windows
    frames = [render(T) for T in poses]
    # what the windows alone do with the third frame: lost at a window
    dots = DotTracker(np.asarray(tgt.points_m)[:, :2])
    tracker = TargetTracker(cam, tgt)
    for i, (frame, T) in enumerate(zip(frames, poses, strict=True)):
        guess = T if i == 0 else None  # the first detection of a rolled target needs a guess
        det = dots.update(frame, order_guess=tracker.pose.project(T) if i == 0 else None)
        res = tracker.process(frame, pose_guess=guess)
        assert res.ok, f"frame {i}: {res.reason}"
        dt, dr = pose_errors(res.cMo, T)
        assert dt < 1e-3 and dr < 2e-3, f"frame {i}"  # m, rad
        if i < 2:
            assert det.ok and res.full_search == (i == 0)
    assert not det.ok and not det.full_search
    assert "window" in det.reason or "no dot" in det.reason
    assert res.full_search and tracker.researches == 1
    assert tracker.full_searches == 2  # the first frame, and the third again in the same frame
    # the search again is ordered by the last pose: by the convention it would be ambiguous
    fresh = DotTracker(np.asarray(tgt.points_m)[:, :2]).update(frames[2])
    assert not fresh.ok and "ambiguous order" in fresh.reason


def test_a_frame_without_the_target_is_still_lost_after_the_search_again(cam, tgt) -> None:
    render = SyntheticCamera(cam, tgt, seed=1).render
    poses = _poses(0.0)
    tracker = TargetTracker(cam, tgt)
    for i, T in enumerate(poses[:2]):
        assert tracker.process(render(T), pose_guess=T if i == 0 else None).ok
    blank = np.full((cam.height_px, cam.width_px), 210, np.uint8)  # the screen, no dots
    res = tracker.process(blank)
    assert not res.ok and res.cMo is None
    assert tracker.researches == 1 and res.full_search
    assert "found 0 dots" in res.reason or "no contrast" in res.reason
