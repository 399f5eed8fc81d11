"""``smvs run --foxglove [--foxglove-address HOST:PORT]``: the run's topics, live (Foxglove WS).

A watcher of :func:`~smvs_cli.runtime.runner.run_realtime` (``attach``/``detach``) with a
thread of its own, like the live view (:mod:`.live`): it reads the control loop's ``latest``
record and the vision loop's ``latest_frame`` (one reference each, never a lock) and
publishes through the Foxglove SDK's WebSocket server (``foxglove-sdk``, the optional extra
``smvs[foxglove]``; the server's sockets run on the SDK's own native threads, without the
GIL).

The messages are the bag's (:func:`~smvs_cli.runtime.runner.step_messages`), with the same
``ros2msg`` schemas (:func:`smvs_cli.bag.schema.msgdef`) and CDR encoding, so the Foxglove app
decodes them as it decodes our bags. Live only: ``/camera/image`` (``sensor_msgs/msg/
CompressedImage``, JPEG, the frame the vision loop used with the detected dots drawn: at most
the vision rate) and ``/camera/path`` (``nav_msgs/msg/Path``, the camera's positions so far,
twice a second). ``configs/foxglove/smvs_live.json`` is a layout for it. Nothing is encoded for
a topic no client subscribed to.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = ["DEFAULT_ADDRESS", "LIVE_TOPICS", "FoxgloveStream", "annotated_frame", "parse_address"]

DEFAULT_ADDRESS = "127.0.0.1:8765"  # the Foxglove app's default WebSocket address
POLL_S = 0.02  # how often the slots are read (s): a fifth of the control period
PATH_S = 0.5  # /camera/path period (s)
PATH_MAX = 1200  # poses kept in /camera/path (2 min at Ts = 0.1 s)

# topic -> message type: the bag's real-time topics but the run record, and two live ones
LIVE_TOPICS: dict[str, str] = {
    "/servo/state": "smvs_msgs/msg/ServoState",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/camera/pose": "geometry_msgs/msg/PoseStamped",
    "/target/pose": "geometry_msgs/msg/PoseStamped",
    "/camera/points": "smvs_msgs/msg/ImagePoints",
    "/camera/frame_info": "smvs_msgs/msg/FrameInfo",
    "/camera/image": "sensor_msgs/msg/CompressedImage",
    "/camera/path": "nav_msgs/msg/Path",
}


def parse_address(text: str, option: str = "--foxglove-address") -> tuple[str, int]:
    """``HOST:PORT`` (port 0: any free one); InputError naming ``option`` otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise InputError(f"{option} {text}: expected HOST:PORT, e.g. {DEFAULT_ADDRESS}")
    return host, int(port)


def annotated_frame(image: Any, points_px: Any) -> Any:
    """The gray frame as BGR with the detected dots circled (green) and numbered."""
    import cv2

    img = np.asarray(image)
    out = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
    if points_px is not None:
        for i, (u, v) in enumerate(np.asarray(points_px, dtype=float)):
            c = (round(u), round(v))
            cv2.circle(out, c, 9, (0, 200, 0), 2, cv2.LINE_AA)
            cv2.putText(out, str(i + 1), (c[0] + 11, c[1] - 11), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (0, 200, 0), 1, cv2.LINE_AA)  # fmt: skip
    return out


class FoxgloveStream:
    """The watcher of ``--foxglove``: ``attach`` starts the WebSocket server on ``address``
    (``port`` says which after a port 0), ``detach`` stops it."""

    def __init__(self, address: str = DEFAULT_ADDRESS) -> None:
        self.host, self.port = parse_address(address)
        self.sent: dict[str, int] = dict.fromkeys(LIVE_TOPICS, 0)
        self.error: str | None = None
        self._server: Any = None
        self._channels: dict[str, Any] = {}
        self.started = threading.Event()  # set when the server listens (``port`` is known)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._path: list[Any] = []  # the /camera/pose messages sent so far

    def attach(self, run: Any) -> None:
        try:
            import foxglove
        except ImportError:
            raise InputError(
                "--foxglove: needs the Foxglove SDK: pip install 'smvs[foxglove]' (foxglove-sdk)"
            ) from None
        from ..bag import schema

        self.run, self.schema = run, schema
        self.source = run.feed.spec
        self.store = schema.typestore()
        ctx = self._ctx = foxglove.Context()  # kept: a dropped context unadvertises everything
        for topic, msgtype in LIVE_TOPICS.items():
            sch = foxglove.Schema(name=msgtype, encoding="ros2msg",
                                  data=schema.msgdef(msgtype).encode())  # fmt: skip
            self._channels[topic] = foxglove.Channel(
                topic, schema=sch, message_encoding="cdr", context=ctx
            )
        try:
            self._server = foxglove.start_server(
                name="smvs run", host=self.host, port=self.port, context=ctx
            )
        except Exception as exc:  # the SDK raises its own error type for a port in use
            raise OSError(
                f"--foxglove-address {self.host}:{self.port}: cannot serve: {exc}"
            ) from None
        self.port = self._server.port
        self._warm_up()
        self._thread = threading.Thread(target=self._loop, name="foxglove", daemon=True)
        self._thread.start()
        self.started.set()

    def _warm_up(self) -> None:
        """Before the RSI server answers: what the stream's thread will call, once (rosbags
        generates its serializers on first use; OpenCV's first JPEG encode and drawing took
        about 170 ms here, holding the GIL)."""
        schema = self.schema
        img = annotated_frame(np.zeros((8, 8), dtype=np.uint8), np.array([[2.0, 2.0]]))
        schema.compressed_image(0, img)
        for msgtype in LIVE_TOPICS.values():
            if msgtype != "nav_msgs/msg/Path":
                self.store.serialize_cdr(schema.example_message(msgtype), msgtype)
        pose = schema.example_message("geometry_msgs/msg/PoseStamped")
        path = self.store.types["nav_msgs/msg/Path"](header=pose.header, poses=[pose])
        self.store.serialize_cdr(path, "nav_msgs/msg/Path")

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _send(self, topic: str, t_ns: int, msg: Any) -> None:
        ch = self._channels[topic]
        data = self.store.serialize_cdr(msg, LIVE_TOPICS[topic])
        ch.log(bytes(data), log_time=int(t_ns))
        self.sent[topic] += 1

    def _loop(self) -> None:
        try:
            self._publish_loop()
        except Exception as exc:  # the stream is for watching: it never ends the run
            self.error = f"{type(exc).__name__}: {exc}"

    def _publish_loop(self) -> None:
        from .runner import step_messages

        run, schema = self.run, self.schema
        k_last, seq_last = -1, -1
        t_path = time.monotonic()
        while not self._stop.wait(POLL_S):
            rec = run.control.latest if run.control is not None else None
            if rec is not None and rec.k != k_last and rec.m.ok and rec.age_s is not None:
                k_last = rec.k
                late = rec.age_s > run.cfg.period_s
                for topic, t_ns, msg in step_messages(
                    run.cfg, schema, run.wall_ns, self.source, rec.m, rec.st,
                    np.asarray(rec.st.q_rad), rec.cmd, rec.age_s, late,
                ):  # fmt: skip
                    if self._channels[topic].has_sinks():
                        self._send(topic, t_ns, msg)
                    if topic == "/camera/pose":
                        self._path.append(msg)
                del self._path[:-PATH_MAX]
            frame = run.vision.latest_frame if run.vision is not None else None
            if frame is not None and frame[1].seq != seq_last:
                cap, m = frame
                seq_last = m.seq
                if self._channels["/camera/image"].has_sinks():
                    img = annotated_frame(cap.image, m.points_px if m.ok else None)
                    self._send("/camera/image", m.wall_ns,
                               schema.compressed_image(m.wall_ns, img))  # fmt: skip
            now = time.monotonic()
            if now - t_path >= PATH_S and self._path:
                t_path = now
                if self._channels["/camera/path"].has_sinks():
                    last = self._path[-1].header
                    t_ns = last.stamp.sec * 1_000_000_000 + last.stamp.nanosec
                    msg = self.store.types["nav_msgs/msg/Path"](header=last, poses=list(self._path))
                    self._send("/camera/path", t_ns, msg)

    def detach(self, summary: dict[str, Any]) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._server is not None:
            self._server.stop()
            self._server = None
        for ch in self._channels.values():
            ch.close()
