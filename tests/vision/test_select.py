"""Marker selection by the target's geometry (smvs_cli.vision.select): the true quadruple is
chosen among distractors, a distractor is never accepted in place of a marker, two equally good
squares are refused, and the number of PnP solves stays within its bound.

Candidates come either from rendered frames measured by the dot tracker's full search, or from
the images of discs computed here independently (each rim projected by cv2.projectPoints, the
polygon's area moments by the shoelace formula)."""

from __future__ import annotations

import dataclasses
import itertools

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from vision_helpers import pose_errors, random_pose

from smvs_cli.config import TargetConfig
from smvs_cli.core.spatial import compact_to_matrix
from smvs_cli.errors import InputError
from smvs_cli.vision.dots import DotTracker
from smvs_cli.vision.render import RenderOptions, SyntheticCamera
from smvs_cli.vision.select import SelectParams, choose_markers

POSE_TOL_M = 1e-3  # m, the tracker's bound for a pose reported ok
POSE_TOL_RAD = 2e-3  # rad
MATCH_PX = 1.0  # px: a candidate within this of a true dot's image is that dot


@dataclasses.dataclass(frozen=True)
class Blob:
    u: float
    v: float
    area_px: float
    cov_px2: tuple[float, float, float]


def _K(cam) -> np.ndarray:
    return np.array([[cam.fx_px, 0, cam.u0_px], [0, cam.fy_px, cam.v0_px], [0, 0, 1.0]])


def disc_blobs(cam, tgt, T, n_rim: int = 720) -> list[Blob]:
    """The image blobs of the target's discs at pose T: rim polygons, shoelace moments."""
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    r = 0.5 * tgt.dot_diameter_m
    a = np.linspace(0, 2 * np.pi, n_rim, endpoint=False)
    out = []
    for c in np.asarray(tgt.points_m, float):
        rim = c + r * np.stack([np.cos(a), np.sin(a), 0 * a], axis=-1)
        uv, _ = cv2.projectPoints(rim, rvec, T[:3, 3], _K(cam), np.zeros(5))
        x, y = uv.reshape(-1, 2).T
        x1, y1 = np.roll(x, -1), np.roll(y, -1)
        cr = x * y1 - x1 * y
        A = cr.sum() / 2
        cx, cy = ((x + x1) * cr).sum() / (6 * A), ((y + y1) * cr).sum() / (6 * A)
        ixx = ((x * x + x * x1 + x1 * x1) * cr).sum() / (12 * A) - cx**2
        iyy = ((y * y + y * y1 + y1 * y1) * cr).sum() / (12 * A) - cy**2
        ixy = ((x * y1 + 2 * x * y + 2 * x1 * y1 + x1 * y) * cr).sum() / (24 * A) - cx * cy
        out.append(Blob(float(cx), float(cy), float(abs(A)), (float(ixx), float(iyy), float(ixy))))
    return out


def round_blob(u: float, v: float, area: float) -> Blob:
    s = area / (4 * np.pi)  # a uniform disc of area pi R^2 has variance R^2 / 4 per axis
    return Blob(u, v, area, (s, s, 0.0))


def assert_never_wrong(choice, true_idx, T) -> None:
    """The invariant: an accepted selection is the true markers, in target order, and the pose
    is right."""
    if choice.ok:
        assert choice.selection.indices == tuple(true_idx), (
            f"distractor accepted: {choice.selection.indices} instead of {tuple(true_idx)}"
        )
        dt, dr = pose_errors(choice.selection.cMo, T)
        assert dt < POSE_TOL_M and dr < POSE_TOL_RAD, (dt, dr)


def _scatter(rng, cam, blobs, k, area_range, keep_off_px):
    """k round distractors inside the image, each at least keep_off_px from every blob."""
    out: list[Blob] = []
    while len(out) < k:
        u, v = rng.uniform(30, cam.width_px - 30), rng.uniform(30, cam.height_px - 30)
        if all(np.hypot(u - b.u, v - b.v) > keep_off_px for b in blobs + out):
            out.append(round_blob(u, v, rng.uniform(*area_range)))
    return out


def _noisy(rng, b: Blob, px: float = 0.005, rel: float = 0.01) -> Blob:
    """A measured blob: centroid noise px (px; the rendered frames' centroid error at noise 2:
    0.02 px would already cost up to 2 mrad near fronto-parallel, for any estimator), area and
    covariance noise rel (relative)."""
    f = 1 + rel * rng.standard_normal()
    return Blob(
        b.u + px * rng.standard_normal(),
        b.v + px * rng.standard_normal(),
        b.area_px * f,
        tuple(c * f for c in b.cov_px2),
    )


def test_true_quadruple_among_random_distractors(cam, tgt) -> None:
    rng = np.random.default_rng(0)
    accepted = 0
    n_cases = 200
    for _ in range(n_cases):
        T = random_pose(rng)
        true = [_noisy(rng, b) for b in disc_blobs(cam, tgt, T)]
        areas = [b.area_px for b in true]
        k = int(rng.integers(1, 9))  # 5..12 candidates
        extra = _scatter(rng, cam, true, k, (0.8 * min(areas), 1.2 * max(areas)), 40.0)
        cands = true + extra
        order = rng.permutation(len(cands))
        shuffled = [cands[i] for i in order]
        where = {int(o): i for i, o in enumerate(order)}
        true_idx = [where[i] for i in range(4)]
        choice = choose_markers(shuffled, cam, tgt)
        assert_never_wrong(choice, true_idx, T)
        accepted += choice.ok
        assert choice.ok or choice.reason.startswith("ambiguous"), choice.reason
    assert accepted >= 0.95 * n_cases  # refusals only for a coincidentally square-like set


def test_a_missing_marker_is_never_replaced_by_a_distractor(cam, tgt) -> None:
    """Three true dots and distractors, one of them of the hidden dot's size 1..3 diameters from
    its place (closer, it would cover the hidden dot's place: an occluder of the dot's size and
    shape, which no geometry tells from the dot): every choice holds a distractor, so each
    must be refused."""
    rng = np.random.default_rng(1)
    for case in range(300):
        T = random_pose(rng)
        true = [_noisy(rng, b) for b in disc_blobs(cam, tgt, T)]
        hidden = int(rng.integers(4))
        h = true[hidden]
        diameter = 2 * np.sqrt(h.area_px / np.pi)  # px
        d, phi = rng.uniform(1.0, 3.0) * diameter, rng.uniform(0, 2 * np.pi)  # px, rad
        near = Blob(h.u + d * np.cos(phi), h.v + d * np.sin(phi), h.area_px, h.cov_px2)
        kept = [b for i, b in enumerate(true) if i != hidden]
        areas = [b.area_px for b in true]
        extra = _scatter(
            rng, cam, [*kept, near], int(rng.integers(0, 6)), (min(areas), max(areas)), 40
        )
        choice = choose_markers([*kept, near, *extra], cam, tgt)
        assert not choice.ok, (case, d, choice.selection)


def test_two_equally_good_squares_are_refused(cam, tgt) -> None:
    # the target twice, side by side at the same depth, and twice as large at twice the depth
    for second in ([0.2, 0.0, 0.55, 0.05, 0.1, 0.0], [0.0, 0.1, 1.1, 0.0, 0.0, 0.1]):
        T1 = compact_to_matrix([-0.15, 0.0, 0.55, 0.05, 0.1, 0.0])
        T2 = compact_to_matrix(second)
        rng = np.random.default_rng(2)
        cands = [_noisy(rng, b) for b in disc_blobs(cam, tgt, T1) + disc_blobs(cam, tgt, T2)]
        choice = choose_markers(cands, cam, tgt)
        assert not choice.ok
        assert choice.reason.startswith("ambiguous"), choice.reason
        # either square alone is found
        for half in (cands[:4], cands[4:]):
            assert choose_markers(half, cam, tgt).ok


def _composite_two_squares(cam, tgt) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A light wall with the target's dots at two poses (the darker of two renders)."""
    opts = RenderOptions(noise_sigma=2.0, background_level=210.0)
    sc = SyntheticCamera(cam, tgt, opts, seed=4)
    T1 = compact_to_matrix([-0.13, 0.0, 0.6, 0.05, -0.1, 0.05])
    T2 = compact_to_matrix([0.13, 0.0, 0.6, -0.05, 0.1, -0.05])
    return np.minimum(sc.render(T1), sc.render(T2)), T1, T2


def test_two_rendered_squares_are_refused(cam, tgt) -> None:
    img, _, _ = _composite_two_squares(cam, tgt)
    det = DotTracker(np.asarray(tgt.points_m)[:, :2]).update(img)
    assert "found 8 dots" in det.reason
    choice = choose_markers(det.dots, cam, tgt)
    assert not choice.ok and choice.reason.startswith("ambiguous"), choice.reason


def _dot_radius_px(cam, tgt, T) -> float:
    return 0.5 * tgt.dot_diameter_m * cam.fx_px / T[2, 3]


def _match(cands, uv_true) -> list[int] | None:
    """Index of the candidate at each true dot's image (within MATCH_PX), None if one is not."""
    out = []
    for u, v in uv_true:
        d = [np.hypot(c.u - u, c.v - v) for c in cands]
        if not d or min(d) > MATCH_PX:
            return None
        out.append(int(np.argmin(d)))
    return out


def test_rendered_frames_with_distractor_blobs(cam, tgt) -> None:
    """Rendered frames (noise 2) with 1..3 dark discs of the dots' size on the screen, away from
    the dots: the full search finds them all, the selection keeps the true four."""
    rng = np.random.default_rng(3)
    sc = SyntheticCamera(cam, tgt, RenderOptions(noise_sigma=2.0), seed=3)
    ref = np.asarray(tgt.points_m)[:, :2]
    n_all_found = 0
    for _ in range(12):
        T = random_pose(rng, z_range=(0.45, 0.7))
        img = sc.render(T)
        blobs = disc_blobs(cam, tgt, T)
        r = _dot_radius_px(cam, tgt, T)
        half = 0.5 * np.asarray(tgt.screen_size_m)
        placed: list[tuple[float, float]] = []
        k = int(rng.integers(1, 4))
        for _ in range(40):  # k distractors on the screen, 4 radii clear of every dot
            if len(placed) == k:
                break
            x, y = rng.uniform(-0.8, 0.8) * half[0], rng.uniform(-0.8, 0.8) * half[1]
            P = T[:3, :3] @ [x, y, 0] + T[:3, 3]
            u, v = cam.fx_px * P[0] / P[2] + cam.u0_px, cam.fy_px * P[1] / P[2] + cam.v0_px
            clear = all(np.hypot(u - b.u, v - b.v) > 4 * r for b in blobs)
            clear &= all(np.hypot(u - a, v - b) > 4 * r for a, b in placed)
            inside = 2 * r < u < cam.width_px - 2 * r and 2 * r < v < cam.height_px - 2 * r
            if clear and inside:
                placed.append((u, v))
                cv2.circle(img, (round(u), round(v)), round(r), 40, -1, cv2.LINE_AA)
        det = DotTracker(ref).update(img)
        idx = _match(det.dots, [(b.u, b.v) for b in blobs])
        choice = choose_markers(det.dots, cam, tgt)
        if idx is None:  # a true dot not among the candidates: only a refusal is right
            assert not choice.ok, choice.selection
            continue
        n_all_found += 1
        assert choice.ok, choice.reason
        assert_never_wrong(choice, idx, T)
    assert n_all_found >= 10


def test_order_guess_on_reacquisition(cam, tgt) -> None:
    """The order as in the dot tracker: the convention within +-35 deg of roll (44 deg is
    ambiguous), beyond it from the guess (a recent pose's projection)."""
    rng = np.random.default_rng(5)
    T44 = compact_to_matrix([0.0, 0.0, 0.5, 0.0, 0.0, np.radians(44.0)])
    true = disc_blobs(cam, tgt, T44)
    extra = _scatter(rng, cam, true, 3, (true[0].area_px, true[0].area_px), 40.0)
    choice = choose_markers(extra + true, cam, tgt)
    assert not choice.ok and "ambiguous order" in choice.reason
    T = compact_to_matrix([0.0, 0.0, 0.5, 0.1, 0.0, np.radians(80.0)])
    guess = compact_to_matrix([0.0, 0.0, 0.5, 0.0, 0.0, np.radians(70.0)])
    true = disc_blobs(cam, tgt, T)
    extra = _scatter(rng, cam, true, 3, (true[0].area_px, true[0].area_px), 40.0)
    gb = disc_blobs(cam, tgt, guess)
    choice = choose_markers(extra + true, cam, tgt, order_guess=np.array([[b.u, b.v] for b in gb]))
    assert choice.ok, choice.reason
    assert_never_wrong(choice, [3, 4, 5, 6], T)


def test_rectangular_target(cam) -> None:
    """A rectangle (2-fold symmetric): two assignments per quadruple, told apart by the fit;
    the other two are the symmetry's, the convention orders them."""
    rect = TargetConfig(
        name="rectangle",
        points_m=((-0.1, -0.06, 0.0), (0.1, -0.06, 0.0), (0.1, 0.06, 0.0), (-0.1, 0.06, 0.0)),
        dot_diameter_m=0.02,
        screen_size_m=(0.3, 0.2),
    )
    rng = np.random.default_rng(6)
    n_ok = 0
    for _ in range(30):
        T = random_pose(rng)
        true = [_noisy(rng, b) for b in disc_blobs(cam, rect, T)]
        extra = _scatter(rng, cam, true, 2, (true[0].area_px, true[0].area_px), 40.0)
        choice = choose_markers(extra + true, cam, rect)
        assert_never_wrong(choice, [2, 3, 4, 5], T)
        n_ok += choice.ok
    assert n_ok >= 28


class _CountingCv2:
    """cv2 with solvePnPGeneric counted (the only PnP solver the selection's pose paths use on
    a cold start: step 3 directly, step 4 through PoseEstimator)."""

    def __init__(self) -> None:
        self.calls = 0

    def __enter__(self):
        self._orig = cv2.solvePnPGeneric

        def counted(*a, **k):
            self.calls += 1
            return self._orig(*a, **k)

        cv2.solvePnPGeneric = counted
        return self

    def __exit__(self, *exc) -> None:
        cv2.solvePnPGeneric = self._orig


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    n=st.integers(4, 12),
    seed=st.integers(0, 2**32 - 1),
    layout=st.sampled_from(["scatter", "grid", "cluster"]),
    max_pnp=st.sampled_from([2, 8, 64]),
)
def test_pnp_evaluations_are_bounded(cam, tgt, n, seed, layout, max_pnp) -> None:
    rng = np.random.default_rng(seed)
    A = float(rng.uniform(300, 1500))  # px^2, one size for all: the hardest case to prune
    if layout == "grid":  # equal dots on a jittered grid: many convex quadruples
        step = 2 * np.sqrt(A / (np.pi * 0.017))  # px, about the target's spacing for this size
        g = [(i, j) for i, j in itertools.product(range(4), range(3))][:n]
        pts = [(100 + step * i + rng.normal(0, 3), 80 + step * j + rng.normal(0, 3)) for i, j in g]
    elif layout == "cluster":
        pts = [tuple(rng.normal([320, 240], 60)) for _ in range(n)]
    else:
        pts = [(rng.uniform(0, 640), rng.uniform(0, 480)) for _ in range(n)]
    cands = [round_blob(float(u), float(v), A * rng.uniform(0.9, 1.1)) for u, v in pts]
    p = SelectParams(max_pnp=max_pnp)
    with _CountingCv2() as counter:
        choice = choose_markers(cands, cam, tgt, params=p)
    assert choice.pnp_evaluations == counter.calls
    assert counter.calls <= p.max_pnp + p.max_refine
    assert choice.quadruples == len(list(itertools.combinations(range(n), 4)))
    assert choice.area_consistent <= choice.convex <= choice.quadruples
    if choice.area_consistent > max_pnp:
        assert not choice.ok and "more than" in choice.reason


def test_counts_on_a_clean_target(cam, tgt) -> None:
    T = compact_to_matrix([0.01, -0.02, 0.55, -0.2, 0.1, 0.05])
    with _CountingCv2() as counter:
        choice = choose_markers(disc_blobs(cam, tgt, T), cam, tgt)
    assert choice.ok and choice.selection.runner_up_score == np.inf
    assert (choice.quadruples, choice.convex, choice.area_consistent) == (1, 1, 1)
    assert counter.calls == choice.pnp_evaluations == 2  # one PnP, one tracker pose
    assert_never_wrong(choice, [0, 1, 2, 3], T)


def test_refusals_and_bad_parameters(cam, tgt) -> None:
    T = compact_to_matrix([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    true = disc_blobs(cam, tgt, T)
    assert "3 candidate dots" in choose_markers(true[:3], cam, tgt).reason
    many = true + [round_blob(20.0 + 30 * i, 20.0, 300.0) for i in range(9)]
    assert "more than 12" in choose_markers(many, cam, tgt).reason
    # a marker 40 % too large for the pose its place implies: refused, not explained away
    big = Blob(true[2].u, true[2].v, 1.4 * true[2].area_px, tuple(1.4 * c for c in true[2].cov_px2))
    assert not choose_markers([*true[:2], big, true[3]], cam, tgt).ok
    for bad in ({"max_pnp": 0}, {"ambiguity_margin": 0.5}, {"area_tolerance": float("nan")}):
        with pytest.raises(InputError, match=next(iter(bad))):
            SelectParams(**bad)
    with pytest.raises(InputError, match="4 coplanar points"):
        choose_markers(true, cam, dataclasses.replace(tgt, points_m=tgt.points_m[:3]))
