"""Clutter near the target: the fraction of first detections found and the pose error of the
tracker (``TargetTracker.process``: the full search, the markers chosen by the target's
geometry among its candidates, ``vision.select.choose_markers``, then the pose and its checks),
the target's polarity honoured. (The numbers before the selection was wired in, from the same
frames, are in ``smvs_cli/vision/README.md``.)

    python bench/vision_clutter.py [--frames N] [--seed S] [--json]

Frames: the Sec 11 camera and target (``webcam``, ``screen_square``) at the accuracy study's
poses (``vision.accuracy.sample_pose``: depth 0.4-0.7 m, tilt up to 30 deg, roll +-30 deg),
rendered by ``SyntheticCamera.render_float``, the distractors painted on the radiance
(anti-aliased, 1/16 px positions), then pixel noise sigma 2 and 8-bit rounding, as ``render``
does. Scenes, N seeded frames each:

- ``blobs``: 1-3 dark ellipses of the dots' size (semi-axes 0.8-1.25 dot radii, level 30-60)
  at random on the screen or on the wall (half each); the wall at a random level 70-200;
- ``cable``: a dark band (6-14 px wide, level 15-45) at a random angle through a random point
  within 60 px of the square's outline;
- ``glare``: 1-3 bright spots (Gaussian, sigma 3-10 px, +80..+250 grey levels) on the screen,
  half of them within 3 dot radii of a dot;
- ``mixed``: one of each;
- ``light``: ``mixed`` on a light-on-dark target (screen 40, dots 210, wall 120), detected
  with the target's ``polarity: light`` and ``polarity: auto``.

Per scene: frames with every dot wholly in view and no distractor touching a dot ("clear": a
detection should find the target), the found fraction on them, found on the frames
where a distractor touches a dot (a partial occlusion: lost is right), pose errors of the found
frames (translation |dt| mm, rotation angle mrad: median / p95 / max), wrong poses (found but
off by more than 1 mm or 2 mrad: must be 0) and the most frequent reasons of the losses.

Then the cost of the selection: PnP solves (counted) and time, on the clutter frames (by the
number of candidates), on a first detection with 4, 8 and 12 candidates (the tracker's whole
first detection, and the full search and the selection alone, timed in turn), and on
synthetic worst cases of 8 and 12 equal-size candidates (the true square plus distractors near
it); medians of repeated calls, on this shared machine.
Last, a hidden marker replaced by a blob of its size d px from its place (``displaced_marker``).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import itertools
import json
import sys
import time
from typing import Any

import cv2
import numpy as np

from smvs_cli.config import load_camera, load_target
from smvs_cli.core.spatial import thetau_from_rotation
from smvs_cli.vision.accuracy import sample_pose
from smvs_cli.vision.dots import Dot, DotParams, DotTracker, measure_dot
from smvs_cli.vision.pose import PoseEstimator
from smvs_cli.vision.render import RenderOptions, SyntheticCamera
from smvs_cli.vision.select import choose_markers
from smvs_cli.vision.tracking import TargetTracker

SHIFT = 4  # cv2 drawing: coordinates in 1/16 px
MATCH_PX = 1.5  # px: a candidate this close to a true dot's image is that dot
WRONG_M, WRONG_RAD = 1e-3, 2e-3  # m, rad: the tracker's bound for a pose reported ok
DARK = RenderOptions(noise_sigma=2.0)
CLEAR_SHARE = 0.6  # frames whose distractors are kept off the dots
LIGHT = RenderOptions(noise_sigma=2.0, screen_level=40.0, dot_level=210.0, background_level=120.0)


def _fix(x: float) -> int:
    return round(x * (1 << SHIFT))


class Scene:
    """One frame's scene: the rendered radiance, the true dots' images, and the painting."""

    def __init__(self, cam: Any, tgt: Any, sc: SyntheticCamera, T: np.ndarray) -> None:
        self.cam, self.tgt, self.T = cam, tgt, T
        self.img = sc.render_float(T)
        self.est = PoseEstimator(cam, tgt)
        d = self.est.discs(T)
        self.uv = d.projections
        self.r_px = np.sqrt(d.areas / np.pi)  # px, each dot's mean image radius
        self.touching = False

    def _paint(self, mask: np.ndarray, level: float) -> None:
        m = mask.astype(float) / 255.0
        self.img = self.img * (1.0 - m) + level * m

    def _mask(self) -> np.ndarray:
        return np.zeros(self.img.shape, np.uint8)

    def _touches(self, dist_px: np.ndarray, reach_px: float) -> bool:
        """A distractor reaching within 2 px of some dot's edge touches it."""
        return bool(np.any(dist_px < self.r_px + reach_px + 2.0))

    def _place(self, touches: bool, clear_only: bool) -> bool:
        """Whether to paint a distractor (not if it touches a dot and clear_only)."""
        if touches and clear_only:
            return False
        self.touching |= touches
        return True

    def on_screen(self, rng: np.random.Generator, margin: float = 0.9) -> tuple[float, float]:
        half = 0.5 * np.asarray(self.tgt.screen_size_m)
        x, y = rng.uniform(-margin, margin, 2) * half
        P = self.T[:3, :3] @ [x, y, 0.0] + self.T[:3, 3]
        K = self.est.K
        return K[0, 0] * P[0] / P[2] + K[0, 2], K[1, 1] * P[1] / P[2] + K[1, 2]

    def blob(
        self, u: float, v: float, r: float, rng: np.random.Generator, level: float, clear: bool
    ) -> bool:
        a, b = r * rng.uniform(0.8, 1.25), r * rng.uniform(0.8, 1.25) * rng.uniform(0.7, 1.0)
        ang = float(rng.uniform(0, 180))
        near = self._touches(np.hypot(self.uv[:, 0] - u, self.uv[:, 1] - v), max(a, b))
        if not self._place(near, clear):
            return False
        m = self._mask()
        cv2.ellipse(
            m, (_fix(u), _fix(v)), (_fix(a), _fix(b)), ang, 0, 360, 255, -1, cv2.LINE_AA, SHIFT
        )
        self._paint(m, level)
        return True

    def cable(self, rng: np.random.Generator, level: float, clear: bool) -> bool:
        c = self.uv.mean(axis=0)
        # through a point within 60 px of the outline: a point on an edge, moved out or in
        k = int(rng.integers(4))
        p0, p1 = self.uv[k], self.uv[(k + 1) % 4]
        on = p0 + rng.uniform(0, 1) * (p1 - p0)
        out = (on - c) / np.linalg.norm(on - c)
        p = on + out * rng.uniform(-60, 60)
        ang = rng.uniform(0, np.pi)
        d = np.array([np.cos(ang), np.sin(ang)])
        width = rng.uniform(6, 14)
        rel = self.uv - p
        near = self._touches(np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]), 0.5 * width)
        if not self._place(near, clear):
            return False
        a, b = p - 2000 * d, p + 2000 * d
        m = self._mask()
        pa, pb = (_fix(a[0]), _fix(a[1])), (_fix(b[0]), _fix(b[1]))
        cv2.line(m, pa, pb, 255, round(width), cv2.LINE_AA, SHIFT)
        self._paint(m, level)
        return True

    def glare(self, u: float, v: float, rng: np.random.Generator, clear: bool) -> bool:
        s, amp = rng.uniform(3, 10), rng.uniform(80, 250)
        reach = s * np.sqrt(2 * np.log(amp / 10.0))  # where the spot adds 10 grey levels
        if not self._place(self._touches(np.hypot(*(self.uv - [u, v]).T), reach), clear):
            return False
        h, w = self.img.shape
        yy, xx = np.ogrid[:h, :w]
        self.img = self.img + amp * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * s * s))
        return True

    def frame(self, rng: np.random.Generator, sigma: float = 2.0) -> np.ndarray:
        img = self.img + sigma * rng.standard_normal(self.img.shape)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def in_view(self) -> bool:
        m = 1.2 * self.r_px + 1.0
        w, h = self.cam.width_px - 1, self.cam.height_px - 1
        u, v = self.uv[:, 0], self.uv[:, 1]
        return bool(np.all((u - m >= 0) & (u + m <= w) & (v - m >= 0) & (v + m <= h)))


def make_scene(kind: str, cam, tgt, rng: np.random.Generator) -> tuple[Scene, np.ndarray]:
    """A frame of scene ``kind``; in CLEAR_SHARE of the frames every distractor is drawn (again,
    up to 50 times) until it touches no dot, in the others where it falls."""
    T = sample_pose(rng)
    light = kind == "light"
    opts = LIGHT if light else DARK
    if kind == "blobs":
        opts = RenderOptions(noise_sigma=2.0, background_level=float(rng.uniform(70, 200)))
    s = Scene(cam, tgt, SyntheticCamera(cam, tgt, opts), T)
    r = float(np.median(s.r_px))
    clear = bool(rng.uniform() < CLEAR_SHARE)
    todo = {
        "blobs": ["blob"] * int(rng.integers(1, 4)),
        "cable": ["cable"],
        "glare": ["glare"] * int(rng.integers(1, 4)),
        "mixed": ["blob", "cable", "glare"],
        "light": ["blob", "cable", "glare"],
    }[kind]
    for what in todo:
        for _ in range(50):
            if what == "blob":
                level = opts.dot_level + float(rng.uniform(-10, 10 if light else 20))
                if rng.uniform() < 0.5:
                    u, v = s.on_screen(rng)
                else:  # the wall: anywhere in the image off the screen
                    u, v = rng.uniform(0, cam.width_px), rng.uniform(0, cam.height_px)
                    if _on_screen_px(s, u, v):
                        continue
                done = s.blob(u, v, r, rng, level, clear)
            elif what == "cable":
                done = s.cable(rng, float(rng.uniform(15, 45)), clear)
            else:
                if rng.uniform() < 0.5:  # near a dot
                    k, ang = int(rng.integers(4)), rng.uniform(0, 2 * np.pi)
                    rad = rng.uniform(1.5, 3.0) * r
                    u, v = s.uv[k, 0] + rad * np.cos(ang), s.uv[k, 1] + rad * np.sin(ang)
                else:
                    u, v = s.on_screen(rng)
                done = s.glare(u, v, rng, clear)
            if done:
                break
    return s, s.frame(rng)


def _on_screen_px(s: Scene, u: float, v: float) -> bool:
    """Whether pixel (u, v) sees the screen (back-projected onto the target plane)."""
    K, T = s.est.K, s.T
    ray = np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
    n, o = T[:3, 2], T[:3, 3]
    t = (n @ o) / (n @ ray)
    P = T[:3, :3].T @ (t * ray - o)
    half = 0.5 * np.asarray(s.tgt.screen_size_m)
    return bool(t > 0 and abs(P[0]) <= half[0] and abs(P[1]) <= half[1])


def _errors(cMo: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    dt = float(np.linalg.norm(cMo[:3, 3] - T[:3, 3]))
    dr = float(np.linalg.norm(thetau_from_rotation(cMo[:3, :3].T @ T[:3, :3])))
    return dt, dr


def detect(tgt, cam, img: np.ndarray) -> tuple[np.ndarray | None, str]:
    """A first detection by the tracker (``TargetTracker.process``: full search, the markers
    chosen among its candidates, pose and checks), the target's polarity honoured."""
    res = TargetTracker(cam, tgt).process(img)
    return (res.cMo if res.ok else None), res.reason


def candidates(cam, tgt, img: np.ndarray, est: PoseEstimator, stats: dict) -> tuple[Dot, ...]:
    """The full search's candidate dots (all it measured, whatever their count), and the
    selection's work on them (``stats["select"]``: candidates, PnP solves, seconds)."""
    pol = "dark" if tgt.polarity == "dark" else "light"  # auto: the light scene's
    det = DotTracker(np.asarray(tgt.points_m)[:, :2], polarity=pol).update(img)
    cands: tuple[Dot, ...] = det.dots
    if len(cands) > 4:
        t0 = time.perf_counter()
        ch = choose_markers(cands, cam, tgt, estimator=est)
        stats["select"].append((len(cands), ch.pnp_evaluations, time.perf_counter() - t0))
    return cands


def missing_true_dots(s: Scene, img: np.ndarray, cands: tuple[Dot, ...]) -> list[str]:
    """For each true dot not among the candidates (no centroid within MATCH_PX of the ellipse
    centre), why ``measure_dot`` rejects it in the full search's window around it."""
    p = DotParams()
    m = p.search_margin_px // 2 + p.mask_dilate_px + 2  # px, as DotTracker's full search
    centres = s.est.discs(s.T).centers
    out = []
    for (u, v), r in zip(centres, s.r_px, strict=True):
        if any(np.hypot(c.u - u, c.v - v) <= MATCH_PX for c in cands):
            continue
        h = int(np.ceil(1.2 * r))
        cu, cv_ = round(u), round(v)
        dot, why = measure_dot(img, cv_ - h - m, cv_ + h + m, cu - h - m, cu + h + m, p)
        out.append(why if dot is None else "measured here, not in the search")
    return out


def _dist(a: list[float], scale: float) -> dict[str, float] | None:
    if not a:
        return None
    x = np.asarray(a) * scale
    return {
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "max": float(x.max()),
    }


def run_scene(kind: str, n: int, seed: int, cam, tgt) -> list[dict[str, Any]]:
    """One scene's frames through the tracker, one result per target polarity tried (dark for
    the dark scenes; light and auto for the light-on-dark one)."""
    rng = np.random.default_rng([seed, list(SCENES).index(kind)])
    pols = ("light", "auto") if kind == "light" else ("dark",)
    tgts = {pol: dataclasses.replace(tgt, polarity=pol) for pol in pols}
    est = PoseEstimator(cam, tgt)
    stats: dict[str, dict[str, Any]] = {pol: {"select": []} for pol in pols}
    rows: dict[str, collections.Counter[str]] = {pol: collections.Counter() for pol in pols}
    errs: dict[str, list[tuple[float, float]]] = {pol: [] for pol in pols}
    worst: dict[str, dict[str, tuple[float, float]]] = {pol: {} for pol in pols}
    reasons: dict[str, collections.Counter[str]] = {pol: collections.Counter() for pol in pols}
    vetoes: dict[str, collections.Counter[str]] = {pol: collections.Counter() for pol in pols}
    for _ in range(n):
        s, img = make_scene(kind, cam, tgt, rng)
        if not s.in_view():
            for pol in pols:
                rows[pol]["out_of_view"] += 1
            continue
        clear = not s.touching
        cat = "clear" if clear else "touching"
        for pol in pols:
            r = rows[pol]
            r[cat] += 1
            cMo, why = detect(tgts[pol], cam, img)
            if clear:
                cands = candidates(cam, tgts[pol], img, est, stats[pol])
                missing = missing_true_dots(s, 255 - img if kind == "light" else img, cands)
                if not missing:
                    r["clear_all_true_candidates"] += 1
                    r["found_clear_all_true"] += cMo is not None
                vetoes[pol].update(_reason_class(w) for w in missing)
            if cMo is None:
                if clear:
                    reasons[pol][_reason_class(why)] += 1
                continue
            dt, dr = _errors(cMo, s.T)
            r[f"found_{cat}"] += 1
            if dt > WRONG_M or dr > WRONG_RAD:
                r[f"wrong_{cat}"] += 1
                worst[pol][cat] = max(worst[pol].get(cat, (0.0, 0.0)), (dt * 1e3, dr * 1e3))
            else:
                errs[pol].append((dt, dr))
    out = []
    for pol in pols:
        o: dict[str, Any] = {"scene": kind, "polarity": pol, "frames": n}
        o.update(rows[pol])
        o["worst_wrong_mm_mrad"] = worst[pol]
        o["translation_mm"] = _dist([a for a, _ in errs[pol]], 1e3)
        o["rotation_mrad"] = _dist([b for _, b in errs[pol]], 1e3)
        o["loss_reasons_clear"] = dict(reasons[pol].most_common(4))
        o["true_dots_rejected_clear"] = dict(vetoes[pol].most_common(4))
        o["select_calls"] = stats[pol]["select"]
        out.append(o)
    return out


def _reason_class(why: str) -> str:
    """A loss reason without its numbers."""
    head = why.split(" (", maxsplit=1)[0]
    return "".join("#" if ch.isdigit() else ch for ch in head).replace("#.##", "#")


def worst_case_cost(cam, tgt, seed: int, repeats: int = 5) -> dict[str, Any]:
    """PnP solves and time of choose_markers with n equal-size candidates: the true square at
    the accuracy study's poses plus n - 4 distractors of its dots' mean size within 1.5 square
    sizes of it (the hardest to prune: right size, near)."""
    rng = np.random.default_rng([seed, 99])
    est = PoseEstimator(cam, tgt)
    out: dict[str, Any] = {}
    for n in (4, 8, 12):
        evals, times, quads, surv = [], [], [], []
        for _ in range(100):
            T = sample_pose(rng)
            d = est.discs(T)
            cands = [
                Dot(
                    u,
                    v,
                    a,
                    np.sqrt(a / np.pi),
                    np.sqrt(a / np.pi),
                    210.0,
                    40.0,
                    (c[0, 0], c[1, 1], c[0, 1]),
                )
                for (u, v), a, c in zip(d.centers, d.areas, d.cov, strict=True)
            ]
            c0, size = d.centers.mean(axis=0), np.ptp(d.centers[:, 0])
            A = float(np.mean(d.areas))
            s2 = A / (4 * np.pi)
            for _ in range(n - 4):
                u, v = c0 + rng.uniform(-1.5, 1.5, 2) * size
                cands.append(Dot(u, v, A, 0, 0, 210.0, 40.0, (s2, s2, 0.0)))
            cands = [cands[i] for i in rng.permutation(n)]
            t = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                ch = choose_markers(cands, cam, tgt, estimator=est)
                t.append(time.perf_counter() - t0)
            evals.append(ch.pnp_evaluations)
            times.append(float(np.median(t)))
            quads.append(ch.quadruples)
            surv.append(ch.area_consistent)
        out[str(n)] = {
            "quadruples": int(max(quads)),
            "after_pruning_max": int(max(surv)),
            "pnp_evaluations_median": float(np.median(evals)),
            "pnp_evaluations_max": int(max(evals)),
            "ms_median": 1e3 * float(np.median(times)),
            "ms_max_of_medians": 1e3 * float(max(times)),
        }
    return out


def displaced_marker(cam, tgt, seed: int, n: int = 1000) -> dict[str, dict[str, int]]:
    """A marker hidden and a blob of its size and shape at distance d (px, random direction)
    from its place, the other three true: over n poses per d, how often the selection accepts
    the blob (every acceptance is a wrong choice) and how often that pose is off by more than
    1 mm or 2 mrad. Candidates: the exact dot images (``PoseEstimator.discs``), no noise."""
    rng = np.random.default_rng([seed, 97])
    est = PoseEstimator(cam, tgt)
    out: dict[str, dict[str, int]] = {}
    for d in (2.0, 5.0, 8.0, 10.0, 15.0, 20.0):
        acc = wrong = 0
        for _ in range(n):
            T = sample_pose(rng)
            di = est.discs(T)
            cands = [
                Dot(u, v, a, 0.0, 0.0, 210.0, 40.0, (c[0, 0], c[1, 1], c[0, 1]))
                for (u, v), a, c in zip(di.centers, di.areas, di.cov, strict=True)
            ]
            k, phi = int(rng.integers(4)), rng.uniform(0, 2 * np.pi)
            h = cands[k]
            cands[k] = Dot(
                h.u + d * np.cos(phi), h.v + d * np.sin(phi), h.area_px, 0, 0, 0, 0, h.cov_px2
            )
            ch = choose_markers(cands, cam, tgt, estimator=est)
            if ch.selection is not None:
                acc += 1
                dt, dr = _errors(ch.selection.cMo, T)
                wrong += dt > WRONG_M or dr > WRONG_RAD
        out[f"{d:g}"] = {"poses": n, "accepted": acc, "wrong_pose": wrong}
    return out


def first_detection_ms(cam, tgt, seed: int, repeats: int = 15) -> dict[str, dict[str, float]]:
    """Median time of a first detection with 4, 8 and 12 candidate dots: a frame at 0.5 m
    (noise 2) with 0, 4, 8 dark discs of the dots' size on the screen, 4 radii from the dots
    and from each other; the full search (dots only) and the selection on its candidates, timed in
    turn on the same frame."""
    rng = np.random.default_rng([seed, 98])
    est = PoseEstimator(cam, tgt)
    T = sample_pose(rng, (0.5, 0.5), 10.0, 10.0)
    ref = np.asarray(tgt.points_m)[:, :2]
    out: dict[str, dict[str, float]] = {}
    for k in (0, 4, 8):
        s = Scene(cam, tgt, SyntheticCamera(cam, tgt, DARK), T)
        r = float(np.median(s.r_px))
        placed: list[tuple[float, float]] = []
        for _ in range(10000):
            if len(placed) == k:
                break
            u, v = s.on_screen(rng, 0.85)
            far = all(np.hypot(u - a, v - b) > 4 * r for a, b in [*placed, *s.uv])
            far &= 3 * r < u < cam.width_px - 3 * r and 3 * r < v < cam.height_px - 3 * r
            if far and s.blob(u, v, r, rng, DARK.dot_level, True):
                placed.append((u, v))
        img = s.frame(rng)
        t_fs, t_sel, t_fd = [], [], []
        tr = TargetTracker(cam, tgt)
        for _ in range(repeats):
            t0 = time.perf_counter()
            det = DotTracker(ref).update(img)
            t1 = time.perf_counter()
            ch = choose_markers(det.dots, cam, tgt, estimator=est)
            t2 = time.perf_counter()
            tr.reset()
            t3 = time.perf_counter()
            res = tr.process(img)
            t4 = time.perf_counter()
            t_fs.append(t1 - t0)
            t_sel.append(t2 - t1)
            t_fd.append(t4 - t3)
        out[str(len(det.dots))] = {
            "full_search_ms": 1e3 * float(np.median(t_fs)),
            "select_ms": 1e3 * float(np.median(t_sel)),
            "first_detection_ms": 1e3 * float(np.median(t_fd)),
            "pnp_evaluations": ch.pnp_evaluations,
            "found": bool(res.ok),
        }
    return out


SCENES = ("blobs", "cable", "glare", "mixed", "light")


def _fmt(d: dict[str, float] | None) -> str:
    return "-" if d is None else f"{d['median']:.3f} / {d['p95']:.3f} / {d['max']:.3f}"


def _pct(k: int, n: int) -> str:
    return "-" if n == 0 else f"{100.0 * k / n:.1f} % ({k}/{n})"


def report(results: list[dict[str, Any]], cost: dict[str, Any], fs: dict[str, Any]) -> str:
    lines = [
        "| scene | polarity | clear frames | found | wrong | all 4 true dots among the "
        "candidates: found | touching frames | found / wrong |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        c, t = r.get("clear", 0), r.get("touching", 0)
        a = r.get("clear_all_true_candidates", 0)
        lines.append(
            f"| {r['scene']} | {r['polarity']} | {c} | {_pct(r.get('found_clear', 0), c)} "
            f"| {r.get('wrong_clear', 0)} | {_pct(r.get('found_clear_all_true', 0), a)} | {t} "
            f"| {r.get('found_touching', 0)} / {r.get('wrong_touching', 0)} |"
        )
    lines += [
        "",
        "pose error of the right poses, median / p95 / max:",
        "",
        "| scene | polarity | translation mm | rotation mrad |",
        "|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['scene']} | {r['polarity']} | {_fmt(r['translation_mm'])} "
            f"| {_fmt(r['rotation_mrad'])} |"
        )
    lines += ["", "wrong poses (worst, mm / mrad):"]
    for r in results:
        if r["worst_wrong_mm_mrad"]:
            lines.append(f"- {r['scene']} ({r['polarity']}): {r['worst_wrong_mm_mrad']}")
    lines += ["", "losses, clear frames (most frequent reasons):"]
    for r in results:
        lines.append(f"- {r['scene']} ({r['polarity']}): {r['loss_reasons_clear']}")
    lines += ["", "true dots not among the candidates, clear frames (measure_dot's reason):"]
    for r in results:
        lines.append(f"- {r['scene']} ({r['polarity']}): {r['true_dots_rejected_clear']}")
    calls = [c for r in results for c in r["select_calls"]]
    lines += [
        "",
        "| candidates | calls | PnP solves median / max | ms median / max |",
        "|---|---|---|---|",
    ]
    for n, grp in itertools.groupby(sorted(calls), key=lambda c: c[0]):
        g = list(grp)
        ev = [e for _, e, _ in g]
        ms = [1e3 * t for _, _, t in g]
        lines.append(
            f"| {n} | {len(g)} | {np.median(ev):.0f} / {max(ev)} "
            f"| {np.median(ms):.2f} / {max(ms):.2f} |"
        )
    lines += [
        "",
        "| first detection, candidates | TargetTracker.process ms | full search ms "
        "| selection ms | PnP solves | found |",
        "|---|---|---|---|---|---|",
        *(
            f"| {n} | {f['first_detection_ms']:.2f} | {f['full_search_ms']:.2f} "
            f"| {f['select_ms']:.2f} | {f['pnp_evaluations']} | {f['found']} |"
            for n, f in fs.items()
        ),
        "",
        "| equal-size candidates near the square | quadruples | left after pruning (max) "
        "| PnP solves median / max | ms median / max |",
        "|---|---|---|---|---|",
    ]
    for n, c in cost.items():
        lines.append(
            f"| {n} | {c['quadruples']} | {c['after_pruning_max']} "
            f"| {c['pnp_evaluations_median']:.0f} / {c['pnp_evaluations_max']} "
            f"| {c['ms_median']:.2f} / {c['ms_max_of_medians']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python bench/vision_clutter.py", description=__doc__)
    ap.add_argument("--frames", type=int, default=200, help="frames per scene")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="the numbers as JSON, not tables")
    args = ap.parse_args(argv)
    if args.frames < 1:
        ap.error(f"--frames: must be >= 1, got {args.frames}")
    cam, tgt = load_camera("webcam"), load_target("screen_square")
    results = [r for k in SCENES for r in run_scene(k, args.frames, args.seed, cam, tgt)]
    cost = worst_case_cost(cam, tgt, args.seed)
    fs = first_detection_ms(cam, tgt, args.seed)
    moved = displaced_marker(cam, tgt, args.seed)
    if args.json:
        doc = {"scenes": results, "cost": cost, "first_detection": fs, "displaced": moved}
        sys.stdout.write(json.dumps(doc, indent=1) + "\n")
    else:
        sys.stdout.write(report(results, cost, fs))
        sys.stdout.write(
            "\nhidden marker, a blob of its size d px from its place (accepted / wrong pose of"
            " poses):\n"
            + "".join(
                f"- d = {d} px: {m['accepted']} / {m['wrong_pose']} of {m['poses']}\n"
                for d, m in moved.items()
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
