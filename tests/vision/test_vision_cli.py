"""``smvs vision render / detect / bench`` through typer's CliRunner, and their bad inputs."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from smvs_cli.cli.main import app
from smvs_cli.core.spatial import compact_to_matrix
from smvs_cli.vision.render import RenderOptions, SyntheticCamera

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_render_then_detect(tmp_path) -> None:
    out = tmp_path / "f.png"
    pose = [0.01, -0.02, 0.55, -0.2, 0.1, 0.05]
    res = run("vision", "render", "--target-pose", *pose, "--out", out, "--noise", 2, "--seed", 3)
    assert res.exit_code == 0, res.output
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.shape == (480, 640)
    res = run("vision", "detect", out, "--json")
    assert res.exit_code == 0, res.output
    (row,) = json.loads(res.stdout)
    assert row["status"] == "ok" and len(row["dots_px"]) == 4
    np.testing.assert_allclose(row["pose"][:3], pose[:3], atol=1e-3)  # m
    np.testing.assert_allclose(row["pose"][3:], pose[3:], atol=2e-3)  # rad
    assert row["reproj_px"] < 0.1  # px
    text = run("vision", "detect", out)
    assert text.exit_code == 0 and " ok " in text.stdout and "reproj" in text.stdout


def test_detect_tracks_a_folder_and_reports_loss(tmp_path, cam, tgt) -> None:
    sc = SyntheticCamera(cam, tgt, RenderOptions(noise_sigma=2.0), seed=2)
    for k in range(5):
        cv2.imwrite(
            str(tmp_path / f"{k}.png"), sc.render(compact_to_matrix([0.003 * k, 0, 0.5, 0.1, 0, 0]))
        )
    cv2.imwrite(str(tmp_path / "5.png"), np.full((480, 640), 200, np.uint8))  # blank
    res = run(
        "vision", "detect", tmp_path, "--json", "--camera", "webcam", "--target", "screen_square"
    )
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert [r["status"] for r in rows] == ["ok"] * 5 + ["lost"]
    assert [r["full_search"] for r in rows[:5]] == [True, False, False, False, False]
    assert rows[5]["pose"] is None and rows[5]["reason"]


def test_bench_runs(tmp_path) -> None:
    res = run("vision", "bench", "--frames", 3, "--repeats", 1, "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert set(out["stages"]) == {
        "full_detection",
        "full_total",
        "tracking_detection",
        "pose",
        "tracking_total",
    }
    assert out["full_searches_after_first_frame"] == 0
    assert all(s["median_ms"] > 0 for s in out["stages"].values())


def _one_line_error(res, *fragments) -> None:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error:")
    for f in fragments:
        assert f in lines[0]


def test_unreadable_image(tmp_path) -> None:
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG garbage")
    _one_line_error(run("vision", "detect", bad), "bad.png", "cannot read")
    _one_line_error(run("vision", "detect", tmp_path / "missing.png"), "missing.png")


def test_camera_index_that_does_not_open() -> None:
    _one_line_error(run("vision", "detect", "webcam:97"), "camera index 97 does not open")


@pytest.mark.parametrize("suffix", [".yml", ".xml"])
def test_calibration_file_with_the_wrong_shape(tmp_path, suffix) -> None:
    p = tmp_path / f"calib{suffix}"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.eye(3)[:2])  # 2x3
    fs.release()
    png = tmp_path / "f.png"
    cv2.imwrite(str(png), np.full((480, 640), 200, np.uint8))
    _one_line_error(run("vision", "detect", png, "--camera", p), "camera_matrix", "3x3", "2x3")
    _one_line_error(
        run(
            "vision",
            "render",
            "--target-pose",
            0,
            0,
            0.5,
            0,
            0,
            0,
            "--out",
            tmp_path / "r.png",
            "--camera",
            p,
        ),
        "camera_matrix",
    )


def test_render_bad_output(tmp_path) -> None:
    args = ("vision", "render", "--target-pose", 0, 0, 0.5, 0, 0, 0, "--out")
    _one_line_error(run(*args, tmp_path / "x.unknown"), "unknown image format")
    _one_line_error(run(*args, tmp_path / "nodir" / "x.png"), "no such folder")
    _one_line_error(run(*args, tmp_path / "x.png", "--target", "nope"), "unknown target config")


def test_cli_import_does_not_load_opencv() -> None:
    import subprocess
    import sys

    code = "import sys, smvs_cli.cli.main; sys.exit('cv2' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
