"""Which of the candidate blobs are the target's markers: selection by the target's geometry.

A full search (first detection, re-acquisition) can find more dot-like blobs than the target
has markers: a marker pen, a screw head, a hole in the screen. ``choose_markers`` picks the
subset that the planar target under perspective explains best, or refuses (``Choice.selection``
None, ``Choice.reason`` says why) when no subset is clearly best. It never prefers a guess to a
loss: a distractor accepted in place of a marker would be a wrong pose.

For a four-marker planar target, over every quadruple of candidates:

1. **Convexity** (no PnP): the four centroids in cyclic order around their centroid (ascending
   atan2(dv, du), the dot order convention of ``dots.py``) must bound a strictly convex
   quadrilateral; the target's points, seen from the front, do.
2. **Dot areas from the homography** (no PnP): the homography H from the target plane (m) to
   the ideal pinhole image (px) through the four centroids is exact, and it predicts the image
   area of each dot: pi r^2 |det dH/dx| at the dot's centre (first order in the dot's size).
   The measured areas must agree within ``prune_area_tolerance``; this rejects quadruples of
   the wrong size or with the wrong distribution of sizes (a far dot larger than a near one).
3. **PnP** (counted in ``Choice.pnp_evaluations``; at most ``max_pnp`` of them, more survivors
   than that are refused as too many): ``cv2.solvePnPGeneric`` with ``SOLVEPNP_IPPE`` on the
   ideal pinhole points, the better of its two solutions refined by ``cv2.solvePnPRefineLM``.
   Score s = max(reprojection / ``max_reproj_px``, area deviation / ``area_tolerance``, shape
   deviation / ``shape_tolerance``), area and shape (blob covariance, relative Frobenius)
   against the exact dot images at that pose (``PoseEstimator.discs``), as ``tracking.py``
   checks them; s <= 1 is acceptable.
4. **The tracker's pose** for the quadruples with s <= ``refine_gate`` (at most
   ``max_refine``, more is ambiguous): ``PoseEstimator.estimate`` (IPPE_SQUARE, LM, the
   ellipse-centre correction), the points in the target order of ``dots.order_dots`` (the
   convention, or ``order_guess``), scored again as in 3.

The best quadruple is accepted when its score is <= 1 and every other quadruple's score is both
> 1 and >= ``ambiguity_margin`` times the best (a quadruple not refined counts with its PnP
score; one pruned before PnP is not explained by any pose). The cyclic assignments of a
quadruple that the target's rotational symmetry relates (all four for a square, two for a
rectangle) fit equally well: one PnP per class, and the order is then the convention's
(``order_dots``, as the dot tracker orders); without symmetry each assignment is an option of
its own (two of them fitting equally well is ambiguous).

Cost: C(n, 4) quadruples for n candidates (70 for 8, 495 for 12), pruned by arithmetic on all of
them at once; the PnP stage is bounded by ``max_pnp`` and ``max_refine``. No IO.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from ..config import CameraConfig, TargetConfig
from ..core.spatial import Array, homogeneous
from ..errors import InputError
from .camera import camera_matrix, dist_coeffs, has_distortion, is_fisheye, normalize_points
from .dots import DotParams, order_dots
from .pose import PoseEstimator, PoseResult

__all__ = ["Candidate", "Choice", "SelectParams", "Selection", "choose_markers"]


class Candidate(Protocol):
    """What a candidate blob must tell (``dots.Dot`` does): centroid (u, v) px, area px^2 and
    the blob's covariance (sxx, syy, sxy) px^2."""

    @property
    def u(self) -> float: ...
    @property
    def v(self) -> float: ...
    @property
    def area_px(self) -> float: ...
    @property
    def cov_px2(self) -> tuple[float, float, float]: ...


@dataclasses.dataclass(frozen=True)
class SelectParams:
    max_candidates: int = 12  # more candidates: refused (C(12, 4) = 495 quadruples)
    max_reproj_px: float = 0.5  # px, as TargetTracker's max_reproj_px
    area_tolerance: float = 0.10  # relative, as TargetTracker's area check
    shape_tolerance: float = 0.08  # relative Frobenius, as TargetTracker's shape check
    prune_area_tolerance: float = 0.35  # relative, homography-predicted areas (before PnP)
    min_turn: float = 0.02  # convexity: |cross| of consecutive edges / (their lengths)
    refine_gate: float = 2.0  # PnP score up to which the tracker's pose is computed
    ambiguity_margin: float = 2.0  # runner-up score / best score, at least
    max_pnp: int = 64  # PnP evaluations (step 3) at most
    max_refine: int = 4  # tracker poses (step 4) at most
    order_margin_rad: float = DotParams().order_margin_rad  # rad, the order convention

    def __post_init__(self) -> None:
        for key in ("max_candidates", "max_pnp", "max_refine"):
            if int(getattr(self, key)) < 1:
                raise InputError(f"{key}: must be >= 1, got {getattr(self, key)}")
        for key in (
            "max_reproj_px",
            "area_tolerance",
            "shape_tolerance",
            "prune_area_tolerance",
            "refine_gate",
        ):
            val = getattr(self, key)
            if not 0.0 < val < np.inf:
                raise InputError(f"{key}: must be a positive finite number, got {val}")
        if not 1.0 <= self.ambiguity_margin < np.inf:
            raise InputError(f"ambiguity_margin: must be >= 1, got {self.ambiguity_margin}")
        if not 0.0 <= self.min_turn < 1.0:
            raise InputError(f"min_turn: must be in 0..1, got {self.min_turn}")


@dataclasses.dataclass(frozen=True)
class Selection:
    """The accepted quadruple: ``indices`` into the candidates and ``points_px`` (4, 2), both in
    target order; ``pose`` the tracker's pose of them (``PoseEstimator.estimate``); ``score``
    (<= 1) and the runner-up's (inf if there was none)."""

    indices: tuple[int, ...]
    points_px: Array
    pose: PoseResult
    score: float
    area_deviation: float  # largest relative |measured / predicted - 1| of the dots' areas
    shape_deviation: float  # largest relative Frobenius deviation of the blob covariances
    runner_up_score: float

    @property
    def cMo(self) -> Array:
        return self.pose.cMo


@dataclasses.dataclass(frozen=True)
class Choice:
    """``selection`` (None when refused, then ``reason`` says why) and the work done:
    ``quadruples`` considered, ``convex`` and ``area_consistent`` ones (steps 1, 2),
    ``pnp_evaluations`` (step 3 plus step 4: each one PnP solve)."""

    selection: Selection | None
    reason: str
    quadruples: int
    convex: int
    area_consistent: int
    pnp_evaluations: int

    @property
    def ok(self) -> bool:
        return self.selection is not None


@dataclasses.dataclass
class _Option:
    quad: tuple[int, ...]  # candidate indices in the order matched to the target's points
    score: float
    area_dev: float = np.inf
    shape_dev: float = np.inf
    pose: PoseResult | None = None
    refined: bool = False
    order_reason: str = ""


def _cyclic_target(points_m: Array) -> tuple[Array, tuple[int, ...]]:
    """The target's point indices in cyclic order (ascending atan2(y, x) about their centroid:
    the image order of the target facing the camera upright), and the cyclic shifts that fit
    differently: one per class of its rotational symmetry (a square: (0,); a rectangle:
    (0, 1); no symmetry: (0, 1, 2, 3))."""
    xy = points_m[:, :2]
    c = xy.mean(axis=0)
    d = xy - c
    ang = np.arctan2(d[:, 1], d[:, 0])
    idx = np.argsort(ang)
    ring = d[idx]
    scale = float(np.max(np.hypot(ring[:, 0], ring[:, 1])))
    symmetric = []
    for s in range(1, 4):
        a = ang[idx][s] - ang[idx][0]
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        if np.allclose(ring @ rot.T, np.roll(ring, -s, axis=0), atol=1e-9 * max(scale, 1.0)):
            symmetric.append(s)
    period = min(symmetric, default=4)  # the symmetric shifts are the multiples of the least
    return idx, tuple(range(period))


def _homographies(src: Array, dst: Array) -> Array:
    """H (m, 3, 3) with dst ~ H src for m sets of 4 point pairs (m, 4, 2), h33 = 1 (DLT)."""
    m = src.shape[0]
    x, y = src[..., 0], src[..., 1]
    u, v = dst[..., 0], dst[..., 1]
    z, o = np.zeros_like(x), np.ones_like(x)
    a1 = np.stack([x, y, o, z, z, z, -u * x, -u * y], axis=-1)
    a2 = np.stack([z, z, z, x, y, o, -v * x, -v * y], axis=-1)
    A = np.concatenate([a1, a2], axis=1)  # (m, 8, 8)
    b = np.concatenate([u, v], axis=1)  # (m, 8)
    h = np.full((m, 9), np.nan)
    det = np.linalg.det(A)
    good = np.abs(det) > 1e-300
    if good.any():
        h[good, :8] = np.linalg.solve(A[good], b[good][..., None])[..., 0]
        h[good, 8] = 1.0
    return h.reshape(m, 3, 3)


@dataclasses.dataclass(frozen=True)
class _Blobs:
    """The candidates' measurements: centroids ``uv`` (n, 2) px, the same on the ideal pinhole
    image ``ideal`` (n, 2) px, areas ``area`` (n,) px^2 and covariances ``cov`` (n, 2, 2) px^2."""

    uv: Array
    ideal: Array
    area: Array
    cov: Array


@dataclasses.dataclass(frozen=True)
class _Stage:
    """What the selection works with: the parameters, the target's points (4, 3) m, their cyclic
    order ``tidx`` and distinct shifts, the candidates' measurements, K and the estimator."""

    p: SelectParams
    pts_m: Array
    tidx: Array
    shifts: tuple[int, ...]
    blobs: _Blobs
    K: Array
    est: PoseEstimator


def _planar_points(target: TargetConfig) -> Array:
    """The target's points (4, 3) m, or InputError if there are not 4 of them at z = 0."""
    pts_m = np.asarray(target.points_m, dtype=float).reshape(-1, 3)
    if pts_m.shape[0] != 4 or np.any(np.abs(pts_m[:, 2]) > 1e-12):
        raise InputError(
            f"target {target.name!r}: marker selection needs 4 coplanar points (z = 0), "
            f"got {pts_m.shape[0]} points"
        )
    return pts_m


def _measure(candidates: Sequence[Candidate], camera: CameraConfig, K: Array) -> _Blobs:
    """The candidates' measurements, the centroids also undistorted onto the ideal pinhole image
    (PnP and the homography work there)."""
    uv = np.array([[c.u, c.v] for c in candidates], dtype=float)
    area = np.array([c.area_px for c in candidates], dtype=float)
    cov = np.array(
        [[[c.cov_px2[0], c.cov_px2[2]], [c.cov_px2[2], c.cov_px2[1]]] for c in candidates]
    )
    if has_distortion(camera):
        nrm = normalize_points(uv, K, dist_coeffs(camera), is_fisheye(camera))
        ideal = nrm * K[[0, 1], [0, 1]] + K[:2, 2]
    else:
        ideal = uv
    return _Blobs(uv, ideal, area, cov)


def _convex_quadruples(ideal: Array, min_turn: float) -> tuple[Array, int]:
    """Step 1: every quadruple of the n points ``ideal`` (n, 2) px in cyclic order (ascending
    atan2 about its centroid), the strictly convex ones (m, 4) and how many there were."""
    quads = np.array(list(itertools.combinations(range(len(ideal)), 4)), dtype=np.intp)
    q = ideal[quads]  # (m, 4, 2)
    c = q.mean(axis=1, keepdims=True)
    ang = np.arctan2(q[..., 1] - c[..., 1], q[..., 0] - c[..., 0])
    srt = np.argsort(ang, axis=1)
    quads = np.take_along_axis(quads, srt, axis=1)
    q = np.take_along_axis(q, srt[..., None], axis=1)
    e = np.roll(q, -1, axis=1) - q  # edges
    e2 = np.roll(e, -1, axis=1)
    cross = e[..., 0] * e2[..., 1] - e[..., 1] * e2[..., 0]
    lens = np.hypot(e[..., 0], e[..., 1]) * np.hypot(e2[..., 0], e2[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        convex = np.all(cross > min_turn * lens, axis=1)
    return quads[convex], len(quads)


def _area_consistent(st: _Stage, quads: Array, dot_diameter_m: float) -> Array:
    """Step 2: the options (m, 4), the cyclic assignments of each quadruple its symmetry leaves
    distinct (column k the candidate matched to target point tidx[k]), whose dot areas agree
    with the homography's prediction within ``prune_area_tolerance``."""
    opt_quads = np.concatenate(
        [quads[:, [(k + s) % 4 for k in range(4)]] for s in st.shifts], axis=0
    ).reshape(-1, 4)
    src = np.broadcast_to(st.pts_m[st.tidx, :2], (len(opt_quads), 4, 2))
    H = _homographies(src, st.blobs.ideal[opt_quads])
    r2 = (0.5 * dot_diameter_m) ** 2
    w = H[:, 2, 0, None] * src[..., 0] + H[:, 2, 1, None] * src[..., 1] + H[:, 2, 2, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        pred = np.pi * r2 * np.abs(np.linalg.det(H))[:, None] / np.abs(w) ** 3
        dev = np.abs(st.blobs.area[opt_quads] / pred - 1.0)
        consistent = np.all(dev <= st.p.prune_area_tolerance, axis=1) & np.all(w > 0, axis=1)
    return opt_quads[consistent]


def _score(st: _Stage, cMo: Array, ordered: Array, err: float) -> tuple[float, float, float]:
    """Score s, area and shape deviations of the candidates ``ordered`` (one per target point)
    against the exact dot images at ``cMo``, the reprojection error ``err`` px."""
    p = st.p
    d = st.est.discs(cMo)
    a_dev = float(np.max(np.abs(st.blobs.area[ordered] / d.areas - 1.0)))
    S = d.cov
    C = st.blobs.cov[ordered]
    s_dev = float(np.max(np.sqrt(((C - S) ** 2).sum(axis=(1, 2)) / (S**2).sum(axis=(1, 2)))))
    # a disc not imaged as an ellipse (nan) or a non-finite error explains nothing
    a_dev, s_dev = (x if np.isfinite(x) else np.inf for x in (a_dev, s_dev))
    e = err if np.isfinite(err) else np.inf
    s = max(e / p.max_reproj_px, a_dev / p.area_tolerance, s_dev / p.shape_tolerance)
    return s, a_dev, s_dev


def _ippe_lm(obj: Array, img: Array, K: Array) -> tuple[float, Array] | None:
    """Step 3's pose: the reprojection error px and cMo of the better (in front, least error)
    IPPE solution refined by LM, None if none is in front."""
    import cv2

    zero = np.zeros(5)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-12)
    _, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, zero, flags=cv2.SOLVEPNP_IPPE)
    best: tuple[float, Array] | None = None
    for rv, tv in zip(rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(obj, rv, tv, K, zero)
        err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
        if tv.ravel()[2] > 0 and (best is None or err < best[0]):
            rv2, tv2 = cv2.solvePnPRefineLM(obj, img, K, zero, rv.copy(), tv.copy(), crit)
            proj, _ = cv2.projectPoints(obj, rv2, tv2, K, zero)
            err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
            best = (err, homogeneous(cv2.Rodrigues(rv2)[0], tv2.ravel()))
    return best


def _evaluate(st: _Stage, opt_quads: Array) -> list[_Option]:
    """Step 3: each option scored at its IPPE/LM pose (one PnP evaluation each); inf when no
    pose has the target in front."""
    obj = np.ascontiguousarray(st.pts_m[st.tidx])
    options: list[_Option] = []
    for oq in opt_quads:
        best = _ippe_lm(obj, np.ascontiguousarray(st.blobs.ideal[oq]), st.K)
        quad = tuple(int(i) for i in oq)
        if best is None or best[1][2, 3] <= 0:
            options.append(_Option(quad, np.inf))
            continue
        s, a_dev, s_dev = _score(st, best[1], oq, best[0])
        options.append(_Option(quad, s, a_dev, s_dev))
    return options


def _refine(st: _Stage, o: _Option, order_guess: Array | None) -> None:
    """Step 4 for one option: its points in target order (the convention's, or the guess's, for
    a symmetric target), the tracker's pose of them and the score again; one PnP evaluation."""
    p = st.p
    inv = np.empty(4, dtype=np.intp)
    inv[st.tidx] = np.arange(4)  # target point j is at position inv[j] of an option
    ordered = np.array(o.quad, dtype=np.intp)[inv]  # candidate index per target point
    if len(st.shifts) < 4:  # symmetric: the order is the convention's (or the guess's)
        ref = st.pts_m[:, :2] if order_guess is None else np.asarray(order_guess, float)
        perm, why = order_dots(st.blobs.uv[ordered], ref.reshape(-1, 2), p.order_margin_rad)
        if perm is None:
            o.order_reason = why
        else:
            ordered = ordered[perm]
    res = st.est.estimate(st.blobs.uv[ordered])
    o.quad, o.pose, o.refined = tuple(int(i) for i in ordered), res, True
    if not res.ok:
        o.score = max(o.score, res.reproj_px / p.max_reproj_px, 1.0 + 1e-9)
        return
    o.score, o.area_dev, o.shape_dev = _score(st, res.cMo, ordered, res.reproj_px)


def _decide(
    options: list[_Option], uv: Array, p: SelectParams, counts: tuple[int, int, int, int]
) -> Choice:
    """The best option if it was refined, fits (score <= 1), every other one does not and is at
    least ``ambiguity_margin`` times worse, and its order is not in doubt; else the refusal."""
    options.sort(key=lambda o: o.score)
    top = options[0]
    runner = options[1].score if len(options) > 1 else np.inf
    if not top.refined or not top.score <= 1.0 or top.pose is None:
        return Choice(
            None,
            f"no four candidates fit the target (best score {top.score:.2f} > 1)",
            *counts,
        )
    if runner <= 1.0 or runner < p.ambiguity_margin * top.score:
        return Choice(
            None,
            f"ambiguous: two quadruples fit the target (scores {top.score:.2f}, {runner:.2f})",
            *counts,
        )
    if top.order_reason:
        return Choice(None, top.order_reason, *counts)
    idx = top.quad
    sel = Selection(
        indices=idx,
        points_px=uv[list(idx)],
        pose=top.pose,
        score=top.score,
        area_deviation=top.area_dev,
        shape_deviation=top.shape_dev,
        runner_up_score=float(runner),
    )
    return Choice(sel, "", *counts)


def _pruned_refusal(p: SelectParams, n_quads: int, n_convex: int, n_consistent: int) -> str:
    """Why the pruning (steps 1, 2) leaves nothing to evaluate, or too much; "" if neither."""
    if n_consistent > p.max_pnp:
        return (
            f"{n_consistent} quadruples of candidates fit the target's shape and dot sizes: "
            f"more than {p.max_pnp} to evaluate"
        )
    if n_consistent == 0:
        if n_convex == 0:
            return "no four candidates form a convex quadrilateral"
        return "no four candidates have the dot sizes the target's shape predicts"
    return ""


def choose_markers(
    candidates: Sequence[Candidate],
    camera: CameraConfig,
    target: TargetConfig,
    order_guess: Array | None = None,
    params: SelectParams | None = None,
    estimator: PoseEstimator | None = None,
) -> Choice:
    """The candidates that are the target's four markers, in target order, or a refusal.

    ``order_guess`` (4, 2) px: where the target points are expected (a recent pose's projection)
    orders the dots instead of the convention. ``estimator``: the tracker's own (same camera,
    target and reprojection limit), or one is made from ``camera`` and ``target``.
    """
    p = params or SelectParams()
    pts_m = _planar_points(target)
    n = len(candidates)
    if n < 4:
        return Choice(None, f"{n} candidate dots, the target has 4", 0, 0, 0, 0)
    if n > p.max_candidates:
        return Choice(
            None, f"{n} candidate dots: more than {p.max_candidates} to choose from", 0, 0, 0, 0
        )
    est = estimator or PoseEstimator(camera, target, max_reproj_px=p.max_reproj_px)
    K = camera_matrix(camera)
    tidx, shifts = _cyclic_target(pts_m)
    st = _Stage(p, pts_m, tidx, shifts, _measure(candidates, camera, K), K, est)

    quads, n_quads = _convex_quadruples(st.blobs.ideal, p.min_turn)  # 1.
    n_convex = len(quads)
    opt_quads = _area_consistent(st, quads, target.dot_diameter_m)  # 2.
    n_consistent = len(opt_quads)
    why = _pruned_refusal(p, n_quads, n_convex, n_consistent)
    if why:
        return Choice(None, why, n_quads, n_convex, n_consistent, 0)

    options = _evaluate(st, opt_quads)  # 3.
    n_pnp = len(options)
    gated = [o for o in options if o.score <= p.refine_gate]
    if len(gated) > p.max_refine:
        return Choice(
            None,
            f"ambiguous: {len(gated)} quadruples fit the target (more than {p.max_refine})",
            n_quads,
            n_convex,
            n_consistent,
            n_pnp,
        )
    for o in gated:  # 4.
        _refine(st, o, order_guess)
    counts = (n_quads, n_convex, n_consistent, n_pnp + len(gated))
    return _decide(options, st.blobs.uv, p, counts)
