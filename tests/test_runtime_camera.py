"""`smvs run --camera`: frame sources, the grabber, frame age, --save-frames and replays."""

from __future__ import annotations

import csv
import itertools
import queue
import time
from pathlib import Path

import numpy as np
import pytest
from rsi_helpers import skip_if_machine_stalled, skip_if_threads_overran
from typer.testing import CliRunner

from smvs_cli.cli.main import app
from smvs_cli.config import load_camera, load_target
from smvs_cli.core.features import pbvs_features
from smvs_cli.core.filters import FeatureFilter
from smvs_cli.core.spatial import compact_to_matrix, inv_se3
from smvs_cli.runtime.camera import DeviceFeed, parse_camera
from smvs_cli.runtime.runner import load_realtime, run_realtime
from smvs_cli.runtime.stops import ExitCode
from smvs_cli.vision.sources import Frame, FrameSource, VideoFileSource
from smvs_cli.vision.tracking import TargetTracker

TS = 0.1  # s: period of configs/realtime/positioning.yaml


def _bag(path: Path) -> dict[str, list]:
    """topic -> [(log time ns, message)]"""
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def _e_by_index(bag: dict[str, list]) -> dict[int, np.ndarray]:
    """/servo/state e keyed by the index of the frame it came from (/camera/frame_info at the
    same stamp: both are stamped with the frame's capture time)."""
    index = {t: m.index for t, m in bag["/camera/frame_info"]}
    return {index[t]: np.array(m.e) for t, m in bag["/servo/state"]}


# ---------------------------------------------------------------------- bad input


def _invoke(args: list[str]):
    return CliRunner().invoke(app, ["run", "positioning", *args])


def _error_lines(res) -> list[str]:
    return [ln for ln in res.output.splitlines() if ln.strip()]


def test_the_real_robot_without_camera_is_refused_and_synthetic_is_explicit():
    res = _invoke(["--backend", "rsi"])
    assert res.exit_code == 2
    (line,) = _error_lines(res)
    assert "--backend rsi needs --camera" in line and "--camera synthetic" in line


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("webcam:0x", "--camera webcam:0x: the camera index must be an integer"),
        ("video:/nonexistent/a.avi", "--camera video:/nonexistent/a.avi: no such video file"),
        ("folder:/nonexistent", "--camera folder:/nonexistent: no such folder"),
        ("/dev/nonexistent-video", "--camera /dev/nonexistent-video: no such device"),
        ("camera7", "--camera camera7: expected synthetic, webcam:N"),
    ],
)
def test_a_bad_camera_is_one_line_naming_it_and_exit_2(spec, words):
    res = _invoke(["--camera", spec])
    assert res.exit_code == 2
    (line,) = _error_lines(res)
    assert words in line


@pytest.mark.parametrize("fps", ["30", "-5"])
def test_a_frame_rate_is_for_a_device_only(fps):
    res = _invoke(["--camera-fps", fps])  # the synthetic camera
    assert res.exit_code == 2
    (line,) = _error_lines(res)
    assert "--camera-fps:" in line


def test_outputs_are_not_overwritten_without_force(tmp_path):
    log, summ, frames = tmp_path / "a.mcap", tmp_path / "s.json", tmp_path / "frames"
    log.write_text("x")
    summ.write_text("x")
    frames.mkdir()
    (frames / "keep.txt").write_text("x")
    for args, option in (
        (["--log", str(log)], "--log"),
        (["--summary-json", str(summ)], "--summary-json"),
        (["--save-frames", str(frames)], "--save-frames"),
    ):
        res = _invoke([*args, "--duration", "0.5"])
        assert res.exit_code == 2, res.output
        (line,) = _error_lines(res)
        assert option in line and "--force" in line
    assert log.read_text() == summ.read_text() == "x"  # untouched


def test_an_unreachable_target_page_is_an_error_before_anything_starts():
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    res = _invoke(["--target-url", f"http://127.0.0.1:{port}"])
    assert res.exit_code == 2
    (line,) = _error_lines(res)
    assert f"--target-url http://127.0.0.1:{port}: the target page does not answer" in line
    assert "control_steps" not in res.output  # no run, no summary


def test_parse_camera_kinds(tmp_path):
    assert parse_camera("synthetic").kind == "synthetic"
    assert parse_camera("webcam:2").device == 2
    assert parse_camera(f"folder:{tmp_path}").path == tmp_path


# ---------------------------------------------------------------------- the grabber


class _QueueSource(FrameSource):
    """A live camera whose frames the test hands over one by one (None: the device ends)."""

    def __init__(self, camera) -> None:
        self.camera = camera
        self.q: queue.Queue = queue.Queue()
        self.closed = False

    def read(self):
        return self.q.get()

    def close(self) -> None:
        self.closed = True
        self.q.put(None)


def _wait(cond, seconds: float = 10.0) -> None:
    t_end = time.monotonic() + seconds
    while not cond():
        assert time.monotonic() < t_end, "the grabber thread did not get there"
        time.sleep(0.001)


def test_the_grabber_keeps_only_the_newest_frame_and_counts_the_rest():
    cam = load_camera("webcam")
    img = np.zeros((cam.height_px, cam.width_px), np.uint8)
    src = _QueueSource(cam)
    feed = DeviceFeed(src, "fake")
    src.q.put(Frame(img, 0.0, 0))
    first = feed.open()  # returns once the first frame is there
    assert first.index == 0
    got = feed.take()  # the first frame, not yet taken by a vision step
    assert got is not None and got.index == 0
    assert feed.take() is None  # nothing newer: the vision step skips, never reuses it
    src.q.put(Frame(img, 0.0, 0))
    _wait(lambda: feed.captured == 2)
    feed.start()  # the vision loop starts: frames from before it are never used
    assert feed.take() is None
    t_put = time.monotonic()
    for i in range(1, 4):
        src.q.put(Frame(img + i, 0.0, i))
    _wait(lambda: feed.captured == 5)
    c = feed.take()
    assert c is not None  # the newest one (grabber numbering)
    assert c.index == 4 and int(c.image[0, 0]) == 3
    assert c.mono_s >= t_put  # s: stamped when the device handed it over
    assert feed.overwritten == 2 and feed.no_new_frame == 2  # two replaced; two empty takes
    src.q.put(None)  # the device stops
    _wait(lambda: feed.error is not None)
    assert feed.take() is None and feed.error == "the device stopped delivering frames"
    feed.close()
    assert src.closed


def test_a_device_without_a_first_frame_is_refused():
    src = _QueueSource(load_camera("webcam"))
    feed = DeviceFeed(src, "fake", first_frame_timeout_s=0.2)
    with pytest.raises(OSError, match=r"--camera fake: no frame within 0\.2 s"):
        feed.open()
    assert src.closed


# ---------------------------------------------------------------------- runs


def _frame_at_rest() -> np.ndarray:
    """The target as seen from the desired pose (e = 0: the robot stays at rest)."""
    from smvs_cli.vision.render import SyntheticCamera

    cfg = load_realtime("positioning")
    cam, tgt = load_camera(cfg.camera), load_target(cfg.target)
    return SyntheticCamera(cam, tgt, seed=0).render(compact_to_matrix(np.asarray(cfg.cstar_M_o)))


class _LiveSource(FrameSource):
    """A camera at ``fps`` delivering one image; ``frames``: then it stops (None)."""

    def __init__(self, image, fps: float, frames: int | None = None) -> None:
        self.camera = load_camera("webcam")
        self.image, self.dt, self.frames = image, 1.0 / fps, frames
        self.i = 0
        self.t_next = time.monotonic()

    def read(self):
        if self.frames is not None and self.i >= self.frames:
            return None
        time.sleep(max(self.t_next - time.monotonic(), 0.0))
        self.t_next += self.dt
        self.i += 1
        return Frame(self.image, 0.0, self.i - 1)


@pytest.mark.slow
def test_a_live_camera_runs_through_the_grabber_and_reports_frame_age(tmp_path):
    cfg = load_realtime("positioning")
    feed = DeviceFeed(_LiveSource(_frame_at_rest(), fps=30.0), "fake:30fps")
    bag = tmp_path / "live.mcap"
    s = run_realtime(cfg, "sim", duration_s=2.0, log=bag, feed=feed)
    skip_if_machine_stalled(s)
    assert s.stop_kind == "completed", s.stop_reason
    assert s.camera == "fake:30fps" and s.frames.camera_kind == "device"
    assert s.loop.vision_lost == 0 and s.frames.frames_used >= 15  # Ts = 0.1 s, 2 s
    # 30 frames/s against 10 vision steps/s: about 2 of every 3 replaced unused
    assert s.frames.feed.frames_overwritten >= s.frames.frames_used
    assert s.errors.e_norm_final < 1e-3  # m, rad: the target seen where it is wanted
    grabber = s.rsi.threads.grabber  # at the vision thread's priority, read inside it
    assert grabber.requested == s.rsi.threads.vision.requested == 70
    if grabber.warning is None:
        assert (grabber.policy, grabber.priority) == ("SCHED_FIFO", 70)
    b = _bag(bag)
    info = [m for _t, m in b["/camera/frame_info"]]
    assert len(info) == len(b["/servo/state"]) <= s.loop.control_steps  # one per command
    ages_ms = np.array([m.age_s for m in info]) * 1e3
    assert s.frames.frame_age_ms.max == pytest.approx(ages_ms.max(), abs=1e-6)  # ms
    assert s.frames.frames_late == int((ages_ms > TS * 1e3).sum())
    assert all(m.source == "fake:30fps" and m.late == (m.age_s > TS) for m in info)
    # the newest frame each period: a command's frame is never older than the one before;
    # the same index again is exactly a held command (no new frame: the measurement held)
    pairs = list(itertools.pairwise(info))
    assert all(b.index >= a.index for a, b in pairs)
    assert sum(b.index == a.index for a, b in pairs) == s.commands_held
    assert len({m.index for m in info}) == s.frames.frames_used
    gaps = sum(b.index - a.index - 1 for a, b in pairs if b.index > a.index)
    # frames: a skipped index was replaced in the grabber, or processed and not used
    assert gaps <= s.frames.feed.frames_overwritten + s.frames.frames_dropped


@pytest.mark.slow
def test_a_camera_that_stops_delivering_is_a_lost_target():
    cfg = load_realtime("positioning")  # camera_timeout_s 0.5 s
    feed = DeviceFeed(_LiveSource(_frame_at_rest(), fps=30.0, frames=30), "fake")
    s = run_realtime(cfg, "sim", duration_s=5.0, feed=feed)
    skip_if_machine_stalled(s)
    assert s.stop_kind == "target_lost" and s.exit_code == ExitCode.TARGET_LOST
    assert "camera fake: the device stopped delivering frames for" in s.stop_reason
    assert s.frames.feed.device_error == "the device stopped delivering frames"
    assert s.server_mode == "stopped" and s.rsi.server.stop_sent


@pytest.mark.slow
def test_saved_frames_replayed_from_a_folder_give_the_same_measured_error(tmp_path):
    """A synthetic run's frames (--save-frames) replayed with --camera folder:DIR: the same
    PNG pixels (lossless) through the same tracker and filter in the same order, so the
    measured e at each frame index is the same to the last bit. The replay does not close
    the loop through the camera (the robot moves, the frames do not follow), so it is e as
    vision computed it that is compared, not the motion. Bound: 1e-12 (m, rad), i.e. equal
    up to float64 rounding, which the deterministic code path does not even use."""
    frames, a, b = tmp_path / "frames", tmp_path / "a.mcap", tmp_path / "b.mcap"
    cfg = load_realtime("positioning")
    sa = run_realtime(cfg, "sim", duration_s=2.0, log=a, camera="synthetic", save_frames=frames)
    skip_if_machine_stalled(sa)
    skip_if_threads_overran(sa)
    assert sa.stop_kind == "completed", sa.stop_reason
    with open(frames / "frames.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == sa.frames_saved == sa.frames.vision_frames_processed >= 15
    assert all((frames / r["file"]).is_file() for r in rows)

    sb = run_realtime(cfg, "sim", duration_s=10.0, log=b, camera=f"folder:{frames}")
    skip_if_machine_stalled(sb)
    skip_if_threads_overran(sb)
    assert sb.stop_kind == "completed" and sb.exit_code == 0
    assert sb.stop_reason == f"replay ended after {len(rows)} frames of folder:{frames}"
    assert sb.frames.camera_kind == "replay" and sb.frames.feed.frames_read == len(rows)
    ea, eb = _e_by_index(_bag(a)), _e_by_index(_bag(b))
    common = sorted(set(ea) & set(eb))
    assert len(common) >= len(ea) - 1 >= 14  # frames used by both runs' control steps
    diff = max(float(np.abs(ea[i] - eb[i]).max()) for i in common)
    assert diff <= 1e-12  # m, rad
    # and the error did change along the run (the comparison is not of constants)
    assert float(np.abs(ea[common[0]] - ea[common[-1]]).max()) > 1e-3  # m, rad


@pytest.mark.slow
def test_a_video_file_replays_through_the_runner(tmp_path):
    """MJPG is lossy: the video's e is compared with the same frames decoded and measured
    offline (the runner's path: tracker, PBVS features, IIR filter), to float64 rounding."""
    import cv2

    frames, video, bag = tmp_path / "frames", tmp_path / "run.avi", tmp_path / "v.mcap"
    cfg = load_realtime("positioning")
    s = run_realtime(cfg, "sim", duration_s=1.5, save_frames=frames)
    skip_if_machine_stalled(s)
    cam = load_camera(cfg.camera)
    w = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10.0,
                        (cam.width_px, cam.height_px), False)  # fmt: skip
    if not w.isOpened():
        pytest.skip("OpenCV's MJPG writer does not open here")
    for p in sorted(frames.glob("frame_*.png")):
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        assert img is not None, p
        w.write(img)
    w.release()

    sv = run_realtime(cfg, "sim", duration_s=10.0, log=bag, camera=f"video:{video}")
    skip_if_machine_stalled(sv)
    assert sv.stop_kind == "completed", sv.stop_reason
    assert sv.stop_reason.startswith("replay ended after") and sv.loop.vision_lost == 0
    e_run = _e_by_index(_bag(bag))

    tracker = TargetTracker(cam, load_target(cfg.target))
    filt = FeatureFilter(cfg.period_s, cfg.iir_pole)
    cstar_M_o = compact_to_matrix(np.asarray(cfg.cstar_M_o))
    e_off = {}
    with VideoFileSource(video, cam) as src:
        for f in src:
            res = tracker.process(f.image)
            assert res.ok and res.cMo is not None, res.reason
            sv_, _ = pbvs_features(inv_se3(res.cMo), inv_se3(cstar_M_o))
            e_off[f.index] = np.array(filt.update(sv_)[1])
    assert len(e_off) == sv.frames.feed.frames_read and set(e_run) <= set(e_off)
    diff = max(float(np.abs(e_run[i] - e_off[i]).max()) for i in e_run)
    assert diff <= 1e-12  # m, rad


@pytest.mark.slow
def test_the_target_page_starts_at_the_control_threads_first_step():
    from smvs_cli.target.layout import build_page_config
    from smvs_cli.target.server import TargetServer

    cfg = load_realtime("tracking")
    page = build_page_config(cfg.task, load_target(cfg.target), cfg.circle, cfg.duration_s, None)
    with TargetServer(page.to_json(), "127.0.0.1", 0) as srv:
        assert srv.state()["t0_unix_ns"] is None
        s = run_realtime(cfg, "sim", duration_s=1.0, target_url=srv.url)
        state = srv.state()
    skip_if_machine_stalled(s)
    assert s.stop_kind == "completed", s.stop_reason
    tp = s.target_page
    assert tp.url == srv.url and tp.started.started_by == "client"
    assert state["t0_unix_ns"] == tp.t0_unix_ns and state["started_by"] == "client"
    # the control thread's first step: after the run's start, within its first second
    assert s.wall_start_ns < tp.t0_unix_ns < s.wall_start_ns + 30e9  # ns


@pytest.mark.slow
def test_a_replay_is_paced_at_ts(tmp_path):
    """One frame per vision step: a 10-frame folder lasts 10 periods."""
    import cv2

    frames = tmp_path / "f"
    frames.mkdir()
    img = _frame_at_rest()
    for i in range(10):
        cv2.imwrite(str(frames / f"img{i:02d}.png"), img)
    s = run_realtime(load_realtime("positioning"), "sim", duration_s=30.0,
                     camera=f"folder:{frames}")  # fmt: skip
    skip_if_machine_stalled(s)
    skip_if_threads_overran(s)
    assert s.stop_reason == f"replay ended after 10 frames of folder:{frames}"
    assert s.frames.feed.frames_read == 10 and s.frames.frames_dropped == 0
    # vision steps: the 10 frames, then the one that found the end (and maybe one more
    # before the main loop, every 20 ms, ended the run)
    assert s.frames.vision_frames_processed == 10 and s.loop.vision_frames >= 11
    assert s.frames.frames_used == 10  # every frame commanded once


def test_saved_frames_read_back_in_order_with_their_indices_and_force_replaces_them(tmp_path):
    from smvs_cli.runtime.camera import Captured, FrameSaver
    from smvs_cli.vision.sources import ImageFilesSource

    cam = load_camera("webcam")
    rng = np.random.default_rng(0)
    imgs = [rng.integers(0, 256, (cam.height_px, cam.width_px), dtype=np.uint8) for _ in range(3)]
    out = tmp_path / "frames"
    saver = FrameSaver(out)
    for k, (img, index) in enumerate(zip(imgs, (7, 9, 12), strict=True)):
        saver.save(Captured(img, index, 0.0), k, 0.1 * k, 1_000 + k)
    saver.close()
    with ImageFilesSource.folder(out, cam) as src:
        back = list(src)
    assert [f.index for f in back] == [7, 9, 12]  # the source's numbers, from frames.csv
    assert all(np.array_equal(f.image, img) for f, img in zip(back, imgs, strict=True))  # PNG
    with pytest.raises(ValueError, match="not empty"):
        FrameSaver(out)
    FrameSaver(out, force=True).close()  # replaces: no frame of the old run is left
    assert sorted(p.name for p in out.iterdir()) == ["frames.csv"]
    with pytest.raises(OSError, match="lists no frames"):
        ImageFilesSource.folder(out, cam)
