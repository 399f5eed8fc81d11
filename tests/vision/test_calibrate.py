"""``smvs vision calibrate`` on views rendered with a known K and distortion."""

from __future__ import annotations

import dataclasses
import json
import shutil

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from smvs_cli.cli.main import app
from smvs_cli.config import load_camera
from smvs_cli.vision.boards import Board, BoardRenderer, random_board_poses
from smvs_cli.vision.calibrate import CalibrationError, View, calibrate, detect_board

DIST = (-0.25, 0.08, 0.001, -0.0005, 0.0)
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def truth(cam):
    return dataclasses.replace(cam, distortion=DIST)


def _render_views(truth, board, folder, n, seed, **pose_kw):
    rnd = BoardRenderer(truth, board, supersample=3)
    folder.mkdir()
    for k, cMb in enumerate(random_board_poses(rnd, n, seed, **pose_kw)):
        cv2.imwrite(str(folder / f"view_{k:02d}.png"), rnd.render(cMb, 1.0, seed + k))
    return folder


@pytest.fixture(scope="module")
def views(truth, tmp_path_factory):
    """20 chessboard views, 9x6 inner corners of 25 mm, 0.32-0.5 m, tilts 15-45 deg, noise 1
    grey level."""
    return _render_views(truth, Board(), tmp_path_factory.mktemp("cal") / "views", 20, 0)


def _assert_close_to(cam, truth) -> None:
    assert abs(cam.fx_px / truth.fx_px - 1) < 0.005  # relative, 0.5 %
    assert abs(cam.fy_px / truth.fy_px - 1) < 0.005  # relative, 0.5 %
    assert abs(cam.u0_px - truth.u0_px) < 0.5  # px
    assert abs(cam.v0_px - truth.v0_px) < 0.5  # px


@pytest.mark.slow
def test_calibrate_recovers_the_camera(views, truth, tmp_path) -> None:
    out, summ = tmp_path / "cam.yml", tmp_path / "summary.json"
    cme = [0.0, 0.07, -0.05, 0.0, 0.0, -1.5707963267948966]
    res = run(
        "vision",
        "calibrate",
        views,
        "--pattern",
        "9x6",
        "--square-mm",
        25,
        "--out",
        out,
        "--summary-json",
        summ,
        "--cme",
        *cme,
    )
    assert res.exit_code == 0, res.output
    assert "reproj RMS px" in res.stdout and "view_19.png" in res.stdout
    cam = load_camera(out)  # smvs reads it ...
    _assert_close_to(cam, truth)
    np.testing.assert_allclose(cam.cMe, cme, atol=1e-12)
    assert (cam.width_px, cam.height_px) == (640, 480)
    assert abs(cam.distortion[0] - DIST[0]) < 0.02  # k1, dimensionless
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)  # ... and so does OpenCV
    K = fs.getNode("camera_matrix").mat()
    d = fs.getNode("distortion_coefficients").mat()
    fs.release()
    np.testing.assert_allclose(
        K[[0, 1, 0, 1], [0, 1, 2, 2]], [cam.fx_px, cam.fy_px, cam.u0_px, cam.v0_px], rtol=1e-12
    )
    np.testing.assert_allclose(d.ravel(), cam.distortion, rtol=1e-12)
    s = json.loads(summ.read_text())
    assert s["views_used"] == 20 and len(s["views"]) == 20
    assert 0 < s["rms_px"] < 0.2  # px, noise 1 grey level
    assert all(0 < v["rms_px"] < 0.3 for v in s["views"])  # px
    assert s["fx_px"] == pytest.approx(cam.fx_px, rel=1e-12)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries
    # an existing output is not overwritten without --force
    before = out.read_bytes()
    res = run("vision", "calibrate", views, "--out", out)
    assert res.exit_code == 2 and "exists" in res.stderr and "--force" in res.stderr
    assert out.read_bytes() == before
    res = run(
        "vision", "calibrate", views, "--out", out, "--force", "--summary-json", summ, "--force"
    )
    assert res.exit_code == 0, res.output
    assert load_camera(out).cMe == (0.0,) * 6


def _refused(folder, tmp_path, *fragments) -> None:
    out = tmp_path / "cam.yml"
    res = run("vision", "calibrate", folder, "--out", out, "--summary-json", tmp_path / "s.json")
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), res.stderr
    for f in fragments:
        assert f in lines[0], lines[0]
    assert list(tmp_path.glob("*.yml")) == [] and not (tmp_path / "s.json").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_three_views_are_refused(views, tmp_path) -> None:
    few = tmp_path / "few"
    few.mkdir()
    for p in sorted(views.iterdir())[:3]:
        shutil.copy(p, few)
    _refused(few, tmp_path, "3 usable views", "at least 5")


def test_identical_views_are_refused(views, tmp_path) -> None:
    same = tmp_path / "same"
    same.mkdir()
    for k in range(10):
        shutil.copy(views / "view_03.png", same / f"copy_{k}.png")
    _refused(same, tmp_path, "1 usable views", "9 repeating an earlier view")


@pytest.mark.slow
def test_fronto_parallel_views_are_refused(truth, tmp_path) -> None:
    flat = _render_views(truth, Board(), tmp_path / "flat", 8, 5, tilt_deg=(0.0, 0.0))
    _refused(flat, tmp_path, "degenerate views", "spread")


def test_images_without_the_board_are_listed_not_fatal(views, truth, tmp_path) -> None:
    mixed = tmp_path / "mixed"
    shutil.copytree(views, mixed)
    cv2.imwrite(str(mixed / "blank.png"), np.full((480, 640), 128, np.uint8))
    res = run("vision", "calibrate", mixed, "--out", tmp_path / "c.yml", "--summary-json", "-")
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    (blank,) = [v for v in s["views"] if v["image"].endswith("blank.png")]
    assert not blank["used"] and "no 9x6 chessboard" in blank["reason"]
    _assert_close_to(load_camera(tmp_path / "c.yml"), truth)


@pytest.mark.slow
def test_circle_grid(truth, tmp_path) -> None:
    board = Board(7, 5, 0.03, circles=True)
    folder = _render_views(truth, board, tmp_path / "circ", 12, 11)
    res = run(
        "vision",
        "calibrate",
        folder,
        "--pattern",
        "7x5",
        "--square-mm",
        30,
        "--circles",
        "--out",
        tmp_path / "c.xml",
    )
    assert res.exit_code == 0, res.output
    _assert_close_to(load_camera(tmp_path / "c.xml"), truth)


def test_bad_options(views, tmp_path) -> None:
    for args, frag in (
        (("--pattern", "9by6"), "--pattern"),
        (("--pattern", "6x6"), "square pattern"),
        (("--square-mm", 0), "--square-mm"),
    ):
        res = run("vision", "calibrate", views, "--out", tmp_path / "c.yml", *args)
        assert res.exit_code == 2 and frag in res.stderr, res.output
    res = run("vision", "calibrate", views, "--out", tmp_path / "c.txt")
    assert res.exit_code == 2 and ".yaml" in res.stderr
    res = run("vision", "calibrate", tmp_path / "nope", "--out", tmp_path / "c.yml")
    assert res.exit_code == 2 and "nope" in res.stderr
    assert list(tmp_path.iterdir()) == []


def test_calibrate_function_refuses_with_the_reason(truth) -> None:
    board = Board()
    rnd = BoardRenderer(truth, board, supersample=2)
    cMb = random_board_poses(rnd, 1, 3)[0]
    corners, reason = detect_board(rnd.render(cMb), board)
    assert corners is not None and reason == ""
    with pytest.raises(CalibrationError, match="2 usable views"):
        calibrate([View("a", corners), View("b", corners + 3.0)], board, (640, 480))
