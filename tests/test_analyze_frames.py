"""`smvs analyze` of a bag with camera frames (`smvs run --log-images`): `<stem>-frames`, the
markers detected again in the recorded frames beside the image points the run logged.

One short real run (positioning, 2 s, synthetic camera, against the KR C4 emulator) is
recorded once for the module; the other bags are that bag rewritten (a frame blanked, the
frames left out)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rsi_helpers import skip_if_machine_stalled

from smvs_cli.analysis.analyze import analyze, frame_track
from smvs_cli.analysis.figures import DPI, frames_note
from smvs_cli.bag.reader import read_bag
from smvs_cli.runtime.runner import load_realtime, run_realtime

pytestmark = pytest.mark.slow

# Largest distance (px) allowed between a marker detected in a recorded frame and the one the
# run's vision thread measured in the same frame before its JPEG encoding (quality 90). The
# JPEG error is a few grey levels per pixel, zero-mean, and a dot's centre averages it over
# the ~500 pixels of a 25 mm dot at 0.45 m: measured 0.0069, 0.0070 and 0.0073 px at most
# over runs of 20, 40 and 40 frames (positioning 2 s and 4 s, tracking 4 s). 0.05 px leaves
# about 7x that margin and is ten times tighter than the 0.5 px of a half-pixel bound.
JPEG_TOL_PX = 0.05


@pytest.fixture(scope="module")
def run_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    bag = tmp_path_factory.mktemp("frames") / "run.mcap"
    s = run_realtime(load_realtime("positioning"), "sim", duration_s=2.0, log=bag, log_images=True)
    skip_if_machine_stalled(s)
    assert s.stop_kind == "completed", s.stop_reason
    return bag


def _by_stamp(bag: Path, topic: str) -> dict[int, Any]:
    """header stamp (ns) -> message of ``topic``, read with rosbags (not smvs's reader)."""
    from rosbags.highlevel import AnyReader

    out: dict[int, Any] = {}
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        for conn, _t, raw in r.messages(connections=conns):
            m = r.deserialize(raw, conn.msgtype)
            out[m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec] = m
    return out


def _rewrite(src: Path, dst: Path, keep: Callable[[str, int], bool], data: Callable) -> None:
    """Copy the bag ``src`` to ``dst`` with the mcap library: the messages of the topics
    ``keep(topic, i)`` (i: the message's number in its topic) accepts, their bytes passed
    through ``data(topic, i, raw)``."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        w = Writer(g)
        w.start(profile=r.get_header().profile, library="test")
        schema_ids: dict[int, int] = {}
        chan_ids: dict[int, int] = {}
        count: dict[str, int] = {}
        for schema, ch, m in r.iter_messages(log_time_order=True):
            if ch.id not in chan_ids:
                if schema.id not in schema_ids:
                    schema_ids[schema.id] = w.register_schema(
                        schema.name, schema.encoding, schema.data
                    )
                chan_ids[ch.id] = w.register_channel(
                    ch.topic, ch.message_encoding, schema_ids[schema.id], dict(ch.metadata)
                )
            i = count.get(ch.topic, 0)
            count[ch.topic] = i + 1
            if keep(ch.topic, i):
                w.add_message(
                    chan_ids[ch.id], m.log_time, data(ch.topic, i, m.data), m.publish_time
                )
        w.finish()


def _blank_frame(bag: Path, dst: Path, k: int) -> int:
    """``bag`` with its frame #k replaced by a uniform grey image (no dots); its stamp."""
    from smvs_cli.bag.schema import compressed_image, typestore

    store = typestore()
    stamp = {}

    def data(topic: str, i: int, raw: bytes) -> bytes:
        if topic != "/camera/image" or i != k:
            return raw
        m = store.deserialize_cdr(raw, "sensor_msgs/msg/CompressedImage")
        t_ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        stamp["t"] = t_ns
        grey = np.full((480, 640), 128, dtype=np.uint8)
        msg = compressed_image(t_ns, grey)
        return bytes(store.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage"))

    _rewrite(bag, dst, lambda t, i: True, data)
    return stamp["t"]


def test_the_frames_figure_is_written_and_its_detections_match_the_logged_points(
    run_bag: Path, tmp_path: Path
) -> None:
    rep = analyze([run_bag], tmp_path / "out")
    fig = tmp_path / "out" / "run-frames.png"
    assert str(fig) in rep["figures"]
    import matplotlib.image

    img = matplotlib.image.imread(fig)
    assert img.shape[:2] == (round(4.8 * DPI), round(10.5 * DPI))  # px: figsize 10.5 x 4.8 in

    track = frame_track(read_bag(run_bag))
    frames = _by_stamp(run_bag, "/camera/image")
    logged = _by_stamp(run_bag, "/camera/points")
    assert sorted(frames) == [int(t) for t in track.stamps_ns]
    assert track.failed == []
    assert len(logged) >= 15  # Ts = 0.1 s, 2 s
    assert set(logged) <= set(frames)  # every logged measurement's frame is in the bag
    index = {int(t): i for i, t in enumerate(track.stamps_ns)}
    worst = 0.0
    moved = 0.0
    first = None
    for t, m in logged.items():
        det = track.points_px[index[t]]
        want = np.stack([np.asarray(m.u), np.asarray(m.v)], axis=1)
        worst = max(worst, float(np.max(np.hypot(*(det - want).T))))
        first = want if first is None else first
        moved = max(moved, float(np.max(np.abs(want - first))))
    assert worst <= JPEG_TOL_PX  # px
    assert moved > 1.0  # px: the markers moved, the comparison is not of one still image
    # the figure's own pairing agrees (its distances are what its right panel draws)
    assert np.all(np.isfinite(track.distance_px))
    assert float(np.max(track.distance_px)) == pytest.approx(worst, abs=1e-12)  # px


def test_a_frame_without_detection_is_counted_and_named(run_bag: Path, tmp_path: Path) -> None:
    bag = tmp_path / "blank.mcap"
    t_blank = _blank_frame(run_bag, bag, 3)
    b = read_bag(bag)
    track = frame_track(b)
    assert [(i, t) for i, t, _ in track.failed] == [(3, t_blank)]
    assert np.all(np.isnan(track.points_px[3]))
    assert np.all(np.isfinite(np.delete(track.points_px, 3, axis=0)))  # found again after it
    n_logged = len(track.logged_frame)
    paired = int(np.sum(np.isfinite(track.distance_px)))
    assert paired == n_logged - int(np.sum(track.logged_frame == 3))
    note = frames_note(track, b.t0_ns)
    assert "detection failed in 1: #3 (t = " in note
    assert f"{len(track.stamps_ns)} frames, markers detected in {len(track.stamps_ns) - 1}" in note
    assert str(tmp_path / "out" / "blank-frames.png") in analyze([bag], tmp_path / "out")["figures"]


def test_a_bag_without_frames_is_analyzed_as_before(run_bag: Path, tmp_path: Path) -> None:
    bare = tmp_path / "run.mcap"
    _rewrite(run_bag, bare, lambda topic, i: topic != "/camera/image", lambda t, i, raw: raw)
    with_frames = analyze([run_bag], tmp_path / "a")
    without = analyze([bare], tmp_path / "b")
    names = sorted(Path(p).name for p in without["figures"])
    assert names == ["run-fig14.png", "run-fig15.png", "run-paths.png", "run-run.png"]
    assert sorted(Path(p).name for p in with_frames["figures"]) == sorted(
        [*names, "run-frames.png"]
    )
    # the same metrics, claims and notes, but for the bag's name in them
    for key in ("metrics", "claims", "notes"):
        a = json.dumps(with_frames[key]).replace(str(run_bag), "BAG")
        b = json.dumps(without[key]).replace(str(bare), "BAG")
        assert a == b


def test_frames_without_a_usable_camera_record_are_refused_before_anything_is_written(
    run_bag: Path, tmp_path: Path
) -> None:
    from smvs_cli.bag.schema import typestore
    from smvs_cli.errors import InputError

    store = typestore()

    def data(topic: str, i: int, raw: bytes) -> bytes:
        if topic != "/smvs/run":
            return raw
        m = store.deserialize_cdr(raw, "smvs_msgs/msg/RunInfo")
        cfg = json.loads(m.config_json)
        del cfg["camera"]
        m.config_json = json.dumps(cfg)
        return bytes(store.serialize_cdr(m, "smvs_msgs/msg/RunInfo"))

    bag = tmp_path / "nocam.mcap"
    _rewrite(run_bag, bag, lambda t, i: True, data)
    with pytest.raises(InputError, match=r"nocam\.mcap: /smvs/run config_json: no 'camera'"):
        analyze([bag], tmp_path / "out")
    assert not (tmp_path / "out").exists()
