"""Bag writer benchmark: the producer's enqueue cost and the writer thread's throughput."""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import schema
from .writer import BagWriter

__all__ = ["MAX_MESSAGES", "BagBench", "bench_bag"]

MAX_MESSAGES = 10_000_000  # three int64 timings each: 240 MB


@dataclasses.dataclass(frozen=True)
class BagBench:
    """``smvs bench bag``: the ``messages`` count and type, the producer's pace (Hz, None: as
    fast as it can); per message, in microseconds: ``put`` (the enqueue alone: median, p99,
    max), building the message (median, p99) and ``put_deferred`` (median, p99); the
    producer's total time (s); the writer's sustained rate (messages / time until the file is
    closed) and its busy rate (messages / time it was busy; None if never), both in msg/s;
    its flushes and the file size (bytes)."""

    messages: int
    message_type: str
    rate_hz: float | None
    enqueue_us_median: float
    enqueue_us_p99: float
    enqueue_us_max: float
    build_us_median: float
    build_us_p99: float
    deferred_enqueue_us_median: float
    deferred_enqueue_us_p99: float
    producer_s: float
    writer_sustained_msgs_per_s: float
    writer_busy_msgs_per_s: float | None
    flushes: int
    file_bytes: int


def bench_bag(messages: int = 20000, rate_hz: float | None = None) -> BagBench:
    """Enqueue ``messages`` ServoState messages (the largest type) and time them.

    The producer builds each message and enqueues it; ``put`` (the enqueue alone) is timed per
    call. Then the same count of JointState messages goes through ``put_deferred`` (built on
    the writer thread), timed per call too. ``rate_hz`` paces the producer (as a real-time
    loop would); None: as fast as it can, which measures the writer's sustained rate
    (messages written / time until the file is closed).
    """
    if not 1 <= messages <= MAX_MESSAGES:
        raise InputError(f"messages must be in 1..{MAX_MESSAGES}, got {messages}")
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise InputError(f"rate_hz must be a finite number > 0 (or None), got {rate_hz}")
    z = np.zeros(6)
    put_ns = np.empty(messages, dtype=np.int64)
    build_ns = np.empty(messages, dtype=np.int64)
    deferred_ns = np.empty(messages, dtype=np.int64)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        w = BagWriter(path)
        ch = w.add_topic("/servo/state", "smvs_msgs/msg/ServoState")
        period = 1.0 / rate_hz if rate_hz else 0.0
        t_start = time.perf_counter()
        for k in range(messages):
            if period:
                while time.perf_counter() < t_start + k * period:
                    pass
            t0 = time.perf_counter_ns()
            msg = schema.servo_state(
                k * 1000,
                controller="smc-acc",
                jacobian="pinv",
                command_kind="acceleration",
                s=z + k,
                s_ref=z,
                e=z + k,
                ed=z,
                edd=z,
                phi=z,
                command=z,
                command_integral=z,
                qdd=z,
                u_plus=0.5,
            )
            t1 = time.perf_counter_ns()
            w.put(ch, k * 1000, msg)
            t2 = time.perf_counter_ns()
            build_ns[k] = t1 - t0
            put_ns[k] = t2 - t1
        t_enqueued = time.perf_counter()
        w.close()
        t_closed = time.perf_counter()
        size = path.stat().st_size
        # the same messages, built on the writer thread (put_deferred): enqueue cost only
        w2 = BagWriter(Path(d) / "deferred.mcap")
        ch2 = w2.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        t_start2 = time.perf_counter()
        for k in range(messages):
            if period:
                while time.perf_counter() < t_start2 + k * period:
                    pass
            t0 = time.perf_counter_ns()
            w2.put_deferred(ch2, k * 1000, schema.joint_state, k * 1000, z, z)
            deferred_ns[k] = time.perf_counter_ns() - t0
        w2.close()
    return BagBench(
        messages=messages,
        message_type="smvs_msgs/msg/ServoState",
        rate_hz=rate_hz,
        enqueue_us_median=float(np.median(put_ns)) / 1e3,
        enqueue_us_p99=float(np.percentile(put_ns, 99)) / 1e3,
        enqueue_us_max=float(put_ns.max()) / 1e3,
        build_us_median=float(np.median(build_ns)) / 1e3,
        build_us_p99=float(np.percentile(build_ns, 99)) / 1e3,
        deferred_enqueue_us_median=float(np.median(deferred_ns)) / 1e3,
        deferred_enqueue_us_p99=float(np.percentile(deferred_ns, 99)) / 1e3,
        producer_s=t_enqueued - t_start,
        writer_sustained_msgs_per_s=messages / (t_closed - t_start),
        writer_busy_msgs_per_s=w.messages_written / w.busy_s if w.busy_s > 0 else None,
        flushes=w.flushes,
        file_bytes=size,
    )
