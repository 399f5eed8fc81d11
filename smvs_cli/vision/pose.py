"""Target pose in the camera frame from the four dot centroids.

Method, per frame:

1. Initial pose: warm start from the previous pose when there is one (Levenberg-Marquardt,
   ``cv2.solvePnPRefineLM``); otherwise, or when the warm start does not converge below the
   reprojection threshold, OpenCV's planar-square solver ``SOLVEPNP_IPPE_SQUARE`` (generic
   ``SOLVEPNP_IPPE`` for a planar target that is not a centred square; ``SOLVEPNP_SQPNP`` for a
   non-planar one). Of IPPE's two solutions the one with the lower reprojection error is taken,
   each refined by LM.
2. Ellipse-centre correction: the centroid of a dot's image is the centre of the projected
   ellipse, not the projection of the disc's centre (they differ by up to ~0.1 px at 0.4 m and
   30 degrees of tilt, enough to cost a few mrad of tilt). With the current pose, each measured
   centroid is moved by (projected disc centre - projected ellipse centre), computed exactly from
   the projected conic, and the pose is refined again by LM (two passes).
3. Reprojection error: RMS over the points, px, of the (corrected) centroids; above
   ``max_reproj_px`` the pose is a loss.

Without distortion the dots' images are computed exactly from the projected conics; with
distortion, from the polygon of each disc's projected rim (``disc_images_distorted``).

A fisheye camera (``distortion_model: equidistant``): the measured points are mapped to the
ideal pinhole image of K (``cv2.fisheye.undistortPoints``) for OpenCV's PnP solvers, which model
plumb-bob distortion only; projections, the dots' images and the reprojection error go through
``cv2.fisheye.projectPoints``, in the real image.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike

from ..config import CameraConfig, TargetConfig
from ..core.spatial import Array, homogeneous, matrix_to_compact
from ..errors import InputError
from .camera import camera_matrix, dist_coeffs, has_distortion, is_fisheye, project_points

__all__ = [
    "DiscImages",
    "PoseEstimator",
    "PoseResult",
    "disc_images",
    "disc_images_distorted",
    "projected_disc_shapes",
    "projected_discs",
]


@dataclasses.dataclass(frozen=True)
class PoseResult:
    """``cMo``: target pose in the camera frame (4x4, m); ``reproj_px``: RMS reprojection error
    (px); ``ok``: below the threshold and in front of the camera."""

    cMo: Array
    reproj_px: float
    ok: bool
    reason: str = ""
    discs: DiscImages | None = None  # the dots' images predicted at cMo

    @property
    def compact(self) -> Array:
        return matrix_to_compact(self.cMo)


@dataclasses.dataclass(frozen=True)
class DiscImages:
    """Images of the target's discs at a pose (pinhole, no distortion), all in px.

    ``centers`` (n, 2): centres of the projected ellipses (what an area centroid measures);
    ``projections`` (n, 2): projections of the disc centres (what PnP models); ``areas`` (n,)
    px^2; ``cov`` (n, 2, 2) px^2: covariance of each uniform ellipse. nan where the image of a
    disc is not an ellipse (the disc is not wholly in front of the camera).
    """

    centers: Array
    projections: Array
    areas: Array
    cov: Array

    @property
    def offsets(self) -> Array | None:
        """centers - projections (n, 2) px, or None if some disc is not imaged as an ellipse."""
        d = self.centers - self.projections
        return d if np.all(np.isfinite(d)) else None


def disc_images(cMo: Array, centers_o: Array, radius_m: float, K: Array) -> DiscImages:
    """The exact images of discs of ``radius_m`` centred at ``centers_o`` in the z = 0 plane.

    With H = K [r1 r2 (R c + t)] the homography from the disc's plane (centred on the disc) to
    the image, the image ellipse's dual conic is C* = H diag(1, 1, -1/r^2) H^T. Scaled to
    C*_33 = -1, its centre is x0 = -C*_{1:2,3} (the pole of the line at infinity) and its shape
    matrix S = C*_{1:2,1:2} + x0 x0^T ({x : (x - x0)^T S^-1 (x - x0) <= 1}); the area is
    pi sqrt(det S) and the covariance of the uniform ellipse S / 4.
    """
    R, t = cMo[:3, :3], cMo[:3, 3]
    centers_o = np.asarray(centers_o, dtype=float).reshape(-1, 3)
    Pc = centers_o @ R.T + t  # (n, 3) disc centres in the camera frame
    n = Pc.shape[0]
    H = np.empty((n, 3, 3))
    H[:, :, 0] = K @ R[:, 0]
    H[:, :, 1] = K @ R[:, 1]
    H[:, :, 2] = Pc @ K.T
    Hd = H * np.array([1.0, 1.0, -1.0 / radius_m**2])
    Cs = Hd @ np.swapaxes(H, 1, 2)
    c33 = Cs[:, 2, 2]
    valid = (c33 < 0) & (Pc[:, 2] > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        Cn = Cs / -c33[:, None, None]
        x0 = -Cn[:, :2, 2]
        S = Cn[:, :2, :2] + x0[:, :, None] * x0[:, None, :]
        det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
        areas = np.pi * np.sqrt(det)
        cp = H[:, :2, 2] / H[:, 2:3, 2]
    x0[~valid] = np.nan
    cp[~valid] = np.nan
    areas[~valid] = np.nan
    S[~valid] = np.nan
    return DiscImages(x0, cp, areas, 0.25 * S)


def disc_images_distorted(
    cMo: Array,
    centers_o: Array,
    radius_m: float,
    K: Array,
    dist: Array,
    n_vertices: int = 180,
    fisheye: bool = False,
) -> DiscImages:
    """The images of the discs through a camera with OpenCV distortion ``dist``.

    Each disc's rim (``n_vertices`` points) is projected with ``cv2.projectPoints`` (or
    ``cv2.fisheye.projectPoints``, ``fisheye``); the image
    blob is the polygon they bound, and its centre, area and covariance are the polygon's exact
    area moments (Green's theorem). (Uniform angular sampling: the centre error is below 1e-3 px
    for the shipped targets; with zero distortion this agrees with ``disc_images``.)
    """
    import cv2

    R, t = cMo[:3, :3], cMo[:3, 3]
    centers_o = np.asarray(centers_o, dtype=float).reshape(-1, 3)
    n = centers_o.shape[0]
    ang = np.linspace(0.0, 2 * np.pi, n_vertices, endpoint=False)
    rim = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=-1) * radius_m
    pts = (centers_o[:, None, :] + rim[None, :, :]).reshape(-1, 3)
    depth = (pts @ R.T + t)[:, 2].reshape(n, n_vertices)
    rvec, _ = cv2.Rodrigues(R)
    tvec = t.reshape(3, 1).copy()
    allp = np.vstack([pts, centers_o])
    uv = project_points(allp, rvec, tvec, K, dist, fisheye)
    poly = uv[: n * n_vertices].reshape(n, n_vertices, 2)
    cp = uv[n * n_vertices :].copy()
    x, y = poly[..., 0], poly[..., 1]
    # moments about the first vertex, for precision
    ox, oy = x[:, :1], y[:, :1]
    x, y = x - ox, y - oy
    x1, y1 = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cr = x * y1 - x1 * y
    A = cr.sum(axis=1) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        cx = ((x + x1) * cr).sum(axis=1) / (6.0 * A)
        cy = ((y + y1) * cr).sum(axis=1) / (6.0 * A)
        ixx = ((x * x + x * x1 + x1 * x1) * cr).sum(axis=1) / (12.0 * A)
        iyy = ((y * y + y * y1 + y1 * y1) * cr).sum(axis=1) / (12.0 * A)
        ixy = ((x * y1 + 2 * x * y + 2 * x1 * y1 + x1 * y) * cr).sum(axis=1) / (24.0 * A)
    cov = np.empty((n, 2, 2))
    cov[:, 0, 0] = ixx - cx**2
    cov[:, 1, 1] = iyy - cy**2
    cov[:, 0, 1] = cov[:, 1, 0] = ixy - cx * cy
    centers = np.stack([cx + ox[:, 0], cy + oy[:, 0]], axis=-1)
    areas = np.abs(A)
    valid = np.all(depth > 0, axis=1) & (areas > 0)
    centers[~valid] = np.nan
    cp[~valid] = np.nan
    areas[~valid] = np.nan
    cov[~valid] = np.nan
    return DiscImages(centers, cp, areas, cov)


def projected_discs(
    cMo: Array, centers_o: Array, radius_m: float, K: Array
) -> tuple[Array, Array, Array]:
    """(ellipse centres (n, 2) px, disc-centre projections (n, 2) px, areas (n,) px^2): see
    ``disc_images``."""
    d = disc_images(cMo, centers_o, radius_m, K)
    return d.centers, d.projections, d.areas


def projected_disc_shapes(cMo: Array, centers_o: Array, radius_m: float, K: Array) -> Array:
    """Covariance matrices (n, 2, 2) px^2 of the images of the discs: see ``disc_images``."""
    return disc_images(cMo, centers_o, radius_m, K).cov


def _square_order(points: Array) -> list[int] | None:
    """Indices that put a centred, axis-aligned z = 0 square into IPPE_SQUARE's order
    ([-l/2, l/2], [l/2, l/2], [l/2, -l/2], [-l/2, -l/2]), or None if it is not one."""
    if points.shape != (4, 3) or np.any(np.abs(points[:, 2]) > 1e-12):
        return None
    half = np.abs(points[0, 0])
    if half <= 0 or not np.allclose(np.abs(points[:, :2]), half, atol=1e-9 * max(half, 1.0)):
        return None
    want = [(-1, 1), (1, 1), (1, -1), (-1, -1)]
    signs = [(int(np.sign(p[0])), int(np.sign(p[1]))) for p in points]
    if sorted(signs) != sorted(want):
        return None
    return [signs.index(w) for w in want]


class PoseEstimator:
    """Pose of the target (its ``points_m``) from their image points, with warm start."""

    def __init__(
        self,
        camera: CameraConfig,
        target: TargetConfig,
        max_reproj_px: float = 0.5,
        correct_ellipse_bias: bool = True,
    ) -> None:
        import cv2

        self._cv2 = cv2
        self.K = camera_matrix(camera)
        self.dist = dist_coeffs(camera)
        self.points = np.asarray(target.points_m, dtype=float).reshape(-1, 3)
        if self.points.shape[0] < 4:
            raise InputError(f"pose estimation needs >= 4 target points, got {len(self.points)}")
        self.radius_m = 0.5 * target.dot_diameter_m
        self.max_reproj_px = max_reproj_px
        self.correct_ellipse_bias = correct_ellipse_bias and self.radius_m > 0
        self._distorted = has_distortion(camera)
        # fisheye: PnP runs on the points mapped to the ideal pinhole image of K (solvePnP*
        # model plumb-bob only); projection and reprojection errors stay in the real image
        self._fisheye = is_fisheye(camera)
        self._pnp_dist = np.zeros(5) if self._fisheye else self.dist
        self._planar = bool(np.all(np.abs(self.points[:, 2]) < 1e-12))
        self._square = _square_order(self.points)
        self._crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-12)

    # ------------------------------------------------------------------ helpers

    def project(self, cMo: Array, points_o: Array | None = None) -> Array:
        """Image points (n, 2), px, of the target points (or ``points_o``) at pose cMo."""
        cv2 = self._cv2
        pts = self.points if points_o is None else points_o
        rvec, _ = cv2.Rodrigues(cMo[:3, :3])
        return project_points(pts, rvec, cMo[:3, 3], self.K, self.dist, self._fisheye)

    def _pnp_points(self, uv: Array) -> Array:
        """The image points PnP sees: as measured, or (fisheye) in the ideal pinhole image."""
        if not self._fisheye:
            return uv
        from .camera import normalize_points

        n = normalize_points(uv, self.K, self.dist, True)
        return np.ascontiguousarray(n * self.K[[0, 1], [0, 1]] + self.K[:2, 2])

    def _rms(self, cMo: Array, uv: Array) -> float:
        return float(np.sqrt(np.mean(np.sum((self.project(cMo) - uv) ** 2, axis=1))))

    def _refine(self, rvec: Array, tvec: Array, uv: Array) -> Array:
        cv2 = self._cv2
        rvec, tvec = cv2.solvePnPRefineLM(
            self.points,
            self._pnp_points(uv),
            self.K,
            self._pnp_dist,
            rvec.copy(),
            tvec.copy(),
            self._crit,
        )
        R, _ = cv2.Rodrigues(rvec)
        return homogeneous(R, tvec.ravel())

    @staticmethod
    def _vecs(cMo: Array) -> tuple[Array, Array]:
        import cv2

        rvec, _ = cv2.Rodrigues(cMo[:3, :3])
        return rvec.reshape(3, 1), cMo[:3, 3].reshape(3, 1).copy()

    def _initial(self, uv: Array) -> list[Array]:
        cv2 = self._cv2
        uv_raw, uv = uv, self._pnp_points(uv)
        if self._planar:
            if self._square is not None:
                idx = self._square
                _, rvecs, tvecs, _ = cv2.solvePnPGeneric(
                    self.points[idx],
                    np.ascontiguousarray(uv[idx]),
                    self.K,
                    self._pnp_dist,
                    flags=cv2.SOLVEPNP_IPPE_SQUARE,
                )
            else:
                _, rvecs, tvecs, _ = cv2.solvePnPGeneric(
                    self.points, uv, self.K, self._pnp_dist, flags=cv2.SOLVEPNP_IPPE
                )
        else:
            _, rvecs, tvecs, _ = cv2.solvePnPGeneric(
                self.points, uv, self.K, self._pnp_dist, flags=cv2.SOLVEPNP_SQPNP
            )
        return [self._refine(r, t, uv_raw) for r, t in zip(rvecs, tvecs, strict=True)]

    def discs(self, cMo: Array) -> DiscImages:
        """The dots' images predicted at pose cMo (exact conics, or polygons with distortion)."""
        if self._distorted:
            return disc_images_distorted(
                cMo, self.points, self.radius_m, self.K, self.dist, fisheye=self._fisheye
            )
        return disc_images(cMo, self.points, self.radius_m, self.K)

    # ------------------------------------------------------------------ estimate

    def estimate(self, uv: ArrayLike, previous: Array | PoseResult | None = None) -> PoseResult:
        """Pose from image points ``uv`` (n, 2) px, in the order of the target points.

        ``previous``: the last pose (4x4) or the last ``PoseResult`` (whose ellipse-centre
        offsets are then reused), the warm start.
        """
        uv = np.ascontiguousarray(np.asarray(uv, dtype=float).reshape(-1, 2))
        if uv.shape[0] != self.points.shape[0]:
            raise InputError(f"expected {self.points.shape[0]} image points, got {uv.shape[0]}")
        if not np.all(np.isfinite(uv)):
            return PoseResult(np.eye(4), float("inf"), False, "non-finite image points")
        prev_pose, prev_delta = _previous(previous)
        cMo: Array | None = None
        discs: DiscImages | None = None
        uv_c = uv
        if prev_pose is not None:
            cMo, discs, uv_c = self._warm_start(uv, prev_pose, prev_delta)
        if cMo is None:
            sols = [s for s in self._initial(uv) if s[2, 3] > 0]
            if not sols:
                return PoseResult(np.eye(4), float("inf"), False, "no solution in front")
            cMo, uv_c = self._cold_start(uv, sols)
        if discs is None:
            discs = self.discs(cMo)
        err = self._rms(cMo, uv_c)
        if cMo[2, 3] <= 0:
            return PoseResult(cMo, err, False, "target behind the camera", discs)
        if not err <= self.max_reproj_px:
            return PoseResult(
                cMo, err, False, f"reprojection error {err:.3f} px > {self.max_reproj_px} px", discs
            )
        return PoseResult(cMo, err, True, "", discs)

    def _warm_start(
        self, uv: Array, prev_pose: Array, prev_delta: Array | None
    ) -> tuple[Array | None, DiscImages | None, Array]:
        """LM from the previous pose (with its ellipse-centre offsets, refined once more when
        they moved by more than 1e-3 px): (cMo, the dots' images at it if computed, the
        corrected points), or (None, None, uv) when it lands behind the camera or above the
        reprojection threshold."""
        correct = self.correct_ellipse_bias
        uv_c = uv
        if correct and prev_delta is None:
            prev_delta = self.discs(prev_pose).offsets
        if correct and prev_delta is not None:
            uv_c = uv - prev_delta
        cMo = self._refine(*self._vecs(prev_pose), uv_c)
        if not (cMo[2, 3] > 0 and self._rms(cMo, uv_c) <= self.max_reproj_px):
            return None, None, uv
        discs: DiscImages | None = None
        if correct:
            discs = self.discs(cMo)
            new = discs.offsets
            if new is not None and (
                prev_delta is None or np.abs(new - prev_delta).max() > 1e-3  # px
            ):
                uv_c = uv - new
                cMo = self._refine(*self._vecs(cMo), uv_c)
                discs = None
        return cMo, discs, uv_c

    def _cold_start(self, uv: Array, sols: list[Array]) -> tuple[Array, Array]:
        """The solution of lowest reprojection error, then two passes of the ellipse-centre
        correction: (cMo, the corrected points)."""
        cMo = min(sols, key=lambda s: self._rms(s, uv))
        uv_c = uv
        if self.correct_ellipse_bias:
            for _ in range(2):
                delta = self.discs(cMo).offsets
                if delta is None:
                    break
                uv_c = uv - delta
                cMo = self._refine(*self._vecs(cMo), uv_c)
        return cMo, uv_c


def _previous(previous: Array | PoseResult | None) -> tuple[Array | None, Array | None]:
    """The warm start's pose and ellipse-centre offsets (those of a ``PoseResult``)."""
    if isinstance(previous, PoseResult):
        delta = previous.discs.offsets if previous.discs is not None else None
        return previous.cMo, delta
    if previous is not None:
        return np.asarray(previous, dtype=float), None
    return None, None
