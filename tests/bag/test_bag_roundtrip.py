"""A bag opens with rosbags' AnyReader and with the mcap reader, and carries its own types."""

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from smvs_cli.bag.reader import bag_info, read_bag
from smvs_cli.bag.schema import TOPICS, quaternion_from_rotation, rotation_from_quaternion
from smvs_cli.sim import SimResult


def test_mcap_reader_decodes_every_message_from_the_bag_definitions(short_bag: Path) -> None:
    """Nothing but mcap and rosbags, starting from an EMPTY typestore: the definitions come
    from the file's schemas."""
    with open(short_bag, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        store = get_typestore(Stores.EMPTY)
        for s in summary.schemas.values():
            store.register(get_types_from_msg(s.data.decode(), s.name))
        counts: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None
            msg: Any = store.deserialize_cdr(message.data, schema.name)
            stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            assert stamp_ns == message.log_time
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert set(counts) == set(TOPICS)
    assert counts["/smvs/run"] == 1
    n = counts["/servo/state"]
    assert n == 301  # 0.3 s at 1 ms, every step recorded
    assert all(counts[t] == n for t in TOPICS if t != "/smvs/run")


def test_anyreader_decodes_every_message(short_bag: Path) -> None:
    with AnyReader([short_bag]) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        assert types == TOPICS
        n = 0
        for conn, _, raw in r.messages():
            r.deserialize(raw, conn.msgtype)
            n += 1
    assert n == 1 + 5 * 301


def test_read_bag_returns_the_simulated_arrays(short_bag: Path, short_run: SimResult) -> None:
    b = read_bag(short_bag)
    assert b.controller == "smc-jerk"
    assert b.order == 3
    np.testing.assert_array_equal(b.e, short_run.e[0])
    np.testing.assert_array_equal(b.phi, short_run.phi[0])
    np.testing.assert_array_equal(b.qd_rad_s, short_run.qd_rad_s[0])
    # the jerk law's command integral is qdd
    np.testing.assert_array_equal(b.command_integral, short_run.qdd_rad_s2[0])
    np.testing.assert_allclose(b.t_s, short_run.t_s, atol=1e-9)  # s
    F_M_C = short_run.camera_poses(0)
    np.testing.assert_array_equal(b.camera_p_m, F_M_C[:, :3, 3])
    np.testing.assert_allclose(b.camera_R, F_M_C[:, :3, :3], atol=1e-12)
    assert b.points_u_px.shape == (301, 4)
    # e(0) = 0 in tracking: the markers sit at the desired image points, a square around
    # (u0, v0) = (320, 240) px: +-0.05 m at 0.5 m with fx = 640 px -> +-64 px
    np.testing.assert_allclose(sorted(b.points_u_px[0]), [256, 256, 384, 384], atol=1e-3)
    assert b.run["command_line"] == "smvs test"
    assert b.summary["e_norm_max"] == pytest.approx(short_run.metrics[0]["e_norm_max"])


def test_bag_info_lists_topics_counts_and_config(short_bag: Path) -> None:
    info = bag_info(short_bag)
    assert info["messages"] == 1 + 5 * 301
    assert info["duration_s"] == pytest.approx(0.3, abs=1e-9)
    assert {t["topic"]: t["type"] for t in info["topics"]} == TOPICS
    assert info["run"]["config"]["task"]["controller"] == "smc-jerk"


def test_quaternion_round_trip(rng: np.random.Generator) -> None:
    from smvs_cli.core.spatial import thetau_to_rotation

    R = thetau_to_rotation(rng.normal(size=(200, 3)) * 1.5)
    R = np.concatenate([R, np.diag([1.0, -1.0, -1.0])[None], np.diag([-1.0, -1.0, 1.0])[None]])
    q = quaternion_from_rotation(R)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(rotation_from_quaternion(q), R, atol=1e-12)


def test_read_bag_without_poses_skips_those_topics(short_bag: Path) -> None:
    b = read_bag(short_bag, poses=False)
    assert b.camera_p_m.shape == (0, 3)
    assert b.camera_R.shape == (0, 3, 3)
    assert b.points_u_px.size == 0
    assert b.e.shape == (301, 6)
