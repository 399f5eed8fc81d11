"""``smvs run --foxglove``: a plain WebSocket client subscribes to a live run and decodes what
it gets with a CDR decoder written here from the advertised ros2msg schema (not the SDK's,
not rosbags'); the bag of the same run is the reference."""

import json
import struct
import threading
from pathlib import Path

import numpy as np
import pytest
import websocket  # websocket-client: in the test extra, as is foxglove-sdk (never skipped)
from rsi_helpers import skip_if_machine_stalled

from smvs_cli.errors import InputError
from smvs_cli.runtime.foxglove import LIVE_TOPICS, FoxgloveStream, parse_address
from smvs_cli.runtime.runner import load_realtime, run_realtime

# the SDK speaks the Foxglove WebSocket protocol under its newer name; a client offers both
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
LAYOUT = Path(__file__).resolve().parents[1] / "configs" / "foxglove" / "smvs_live.json"

# ---------------------------------------------------------------------- an independent CDR


PRIMITIVES = {  # ros2msg type -> struct format (little endian), size
    "bool": ("?", 1), "byte": ("B", 1), "char": ("B", 1), "int8": ("b", 1), "uint8": ("B", 1),
    "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4), "uint32": ("I", 4),
    "int64": ("q", 8), "uint64": ("Q", 8), "float32": ("f", 4), "float64": ("d", 8),
}  # fmt: skip


def parse_msgdef(name: str, text: str) -> dict[str, list[tuple[str, str, int | None]]]:
    """ros2msg text (the main type, then ``MSG: pkg/Type`` sections after ``===`` lines) ->
    {type: [(field type, field name, array length: None scalar, -1 sequence, N fixed)]}."""
    types: dict[str, list[tuple[str, str, int | None]]] = {}
    current = name
    types[current] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith("==="):
            continue
        if line.startswith("MSG:"):
            current = line.split(":", 1)[1].strip()
            types[current] = []
            continue
        ftype, fname = line.split()[:2]
        if "=" in fname or "=" in line.split(None, 1)[1]:
            continue  # a constant
        count: int | None = None
        if ftype.endswith("]"):
            ftype, n = ftype[:-1].split("[")
            count = int(n) if n and not n.startswith("<=") else -1
        types[current].append((ftype, fname, count))
    return types


def _resolve(ftype: str, owner: str, types: dict) -> str:
    """A field's complex type by the section names: pkg/Type or pkg/msg/Type, or a bare Type
    of the owner's package."""
    if ftype == "Header":
        ftype = "std_msgs/Header"
    if "/" not in ftype:
        ftype = f"{owner.split('/', maxsplit=1)[0]}/{ftype}"
    pkg, base = ftype.split("/")[0], ftype.split("/")[-1]
    for cand in (ftype, f"{pkg}/msg/{base}", f"{pkg}/{base}"):
        if cand in types:
            return cand
    raise KeyError(f"no definition of {ftype} in the schema")


class Cdr:
    """XCDR1 little endian: a 4-byte encapsulation header, then each primitive aligned to its
    size from the end of the header; strings are uint32 length with the NUL, sequences a
    uint32 count."""

    def __init__(self, data: bytes, types: dict) -> None:
        assert data[:2] == b"\x00\x01", "CDR_LE encapsulation"
        self.buf, self.pos, self.types = data[4:], 0, types

    def _prim(self, ftype: str) -> object:
        fmt, size = PRIMITIVES[ftype]
        self.pos += -self.pos % size
        (v,) = struct.unpack_from("<" + fmt, self.buf, self.pos)
        self.pos += size
        return v

    def _one(self, ftype: str, owner: str) -> object:
        if ftype in PRIMITIVES:
            return self._prim(ftype)
        if ftype == "string":
            n = self._prim("uint32")
            s = self.buf[self.pos : self.pos + n - 1].decode()
            self.pos += n
            return s
        if ftype in ("time", "builtin_interfaces/Time"):
            ftype = "builtin_interfaces/Time"
        return self.read(_resolve(ftype, owner, self.types))

    def read(self, typename: str) -> dict:
        out = {}
        for ftype, fname, count in self.types[typename]:
            if count is None:
                out[fname] = self._one(ftype, typename)
            else:
                n = self._prim("uint32") if count == -1 else count
                out[fname] = [self._one(ftype, typename) for _ in range(n)]
        return out


def test_the_decoder_reads_a_hand_made_message():
    # std_msgs/Header then float64[2], uint8[] and a bool, laid out by hand
    schema = "std_msgs/Header header\nfloat64[2] v\nuint8[] b\nbool ok\n" + (
        "================================================================================\n"
        "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
        "================================================================================\n"
        "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    )
    body = struct.pack("<iI", 7, 9) + struct.pack("<I", 2) + b"F\x00"  # 14 bytes
    body += b"\x00\x00" + struct.pack("<dd", 1.5, -2.0)  # aligned to 8 at 16
    body += struct.pack("<I", 3) + b"\x01\x02\x03" + b"\x01"
    msg = Cdr(b"\x00\x01\x00\x00" + body, parse_msgdef("t/T", schema)).read("t/T")
    assert msg == {"header": {"stamp": {"sec": 7, "nanosec": 9}, "frame_id": "F"},
                   "v": [1.5, -2.0], "b": [1, 2, 3], "ok": True}  # fmt: skip


# ---------------------------------------------------------------------- the stream of a run


def _client(stream: FoxgloveStream, got: dict, ready: threading.Event) -> None:
    """Connect, subscribe to /servo/state and /camera/image, keep the advertised channels
    and the first three messages of each (subscription id, log time, payload)."""
    try:
        if not stream.started.wait(60.0):  # attach: before the RSI server starts
            raise TimeoutError("the stream never started")
        ws = websocket.create_connection(stream.url, subprotocols=SUBPROTOCOLS, timeout=20)
        got["subprotocol"] = ws.getsubprotocol()
        wanted = {"/servo/state": 1, "/camera/image": 2}
        msgs: dict[int, list] = {1: [], 2: []}
        while min(len(v) for v in msgs.values()) < 3:
            op, data = ws.recv_data()
            if op == websocket.ABNF.OPCODE_TEXT:
                m = json.loads(data)
                if m["op"] == "advertise":
                    got["channels"] = {c["topic"]: c for c in m["channels"]}
                    subs = [{"id": i, "channelId": got["channels"][t]["id"]}
                            for t, i in wanted.items()]  # fmt: skip
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif op == websocket.ABNF.OPCODE_BINARY and data[0] == 0x01:  # message data
                sub, log_time = struct.unpack_from("<IQ", data, 1)
                msgs[sub].append((log_time, bytes(data[13:])))
        got["messages"] = msgs
        ws.close()
    except Exception as exc:  # reported by the test
        got["error"] = repr(exc)
    finally:
        ready.set()


def test_a_client_decodes_the_live_servo_state_as_the_bag_has_it(tmp_path):
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "run.mcap"
    stream = FoxgloveStream("127.0.0.1:0")
    got: dict = {}
    done = threading.Event()
    th = threading.Thread(target=_client, args=(stream, got, done), daemon=True)
    th.start()
    s = run_realtime(load_realtime("positioning"), "sim", duration_s=4.0, log=bag,
                     watchers=[stream])  # fmt: skip
    skip_if_machine_stalled(s)
    done.wait(5.0)
    assert "error" not in got, got.get("error")
    assert got["subprotocol"] in SUBPROTOCOLS
    chans = got["channels"]
    assert set(chans) == set(LIVE_TOPICS)
    ch = chans["/servo/state"]
    assert (ch["encoding"], ch["schemaEncoding"]) == ("cdr", "ros2msg")
    assert ch["schemaName"] == "smvs_msgs/msg/ServoState"
    types = parse_msgdef(ch["schemaName"], ch["schema"])
    live = [(t, Cdr(p, types).read(ch["schemaName"])) for t, p in got["messages"][1]]
    # the bag's records of the same control steps (same stamps), read by rosbags
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/servo/state"]
        logged = {t: reader.deserialize(raw, c.msgtype)
                  for c, t, raw in reader.messages(connections=conns)}  # fmt: skip
    for log_time, m in live:
        stamp = m["header"]["stamp"]["sec"] * 1_000_000_000 + m["header"]["stamp"]["nanosec"]
        assert stamp == log_time  # the log time is the frame's capture time
        ref = logged[stamp]
        assert m["controller"] == ref.controller == "smc-acc"
        assert m["command_kind"] == ref.command_kind
        for field in ("s", "e", "ed", "phi", "command", "command_integral"):
            assert np.array_equal(m[field], getattr(ref, field)), field  # the same float64s
        assert m["u_plus"] == ref.u_plus
    # the camera frame: JPEG with the dots drawn (colour), decodable by OpenCV
    import cv2

    ich = chans["/camera/image"]
    itypes = parse_msgdef(ich["schemaName"], ich["schema"])
    img_msg = Cdr(got["messages"][2][0][1], itypes).read(ich["schemaName"])
    assert img_msg["format"] == "jpeg"
    img = cv2.imdecode(np.frombuffer(bytes(img_msg["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape == (480, 640, 3)
    green = (img[:, :, 1].astype(int) - img[:, :, 0] > 100) & (img[:, :, 1] > 150)
    assert green.sum() > 100  # px: the four circles drawn round the dots
    assert stream.error is None


def test_the_layout_names_only_streamed_topics():
    layout = json.loads(LAYOUT.read_text())
    text = json.dumps(layout["configById"])
    topics = {t for t in LIVE_TOPICS if f'"{t}' in text or f'"{t}.' in text}
    assert {"/servo/state", "/camera/image", "/camera/path"} <= topics
    for path in (p["value"] for cfg in layout["configById"].values()
                 for p in cfg.get("paths", [])):  # fmt: skip
        assert path.split(".")[0] in LIVE_TOPICS, path


def test_bad_addresses_are_input_errors():
    for bad in ("8765", "host:", ":80", "h:99999", "h:x"):
        with pytest.raises(InputError, match="--foxglove-address"):
            parse_address(bad)
    assert parse_address("0.0.0.0:0") == ("0.0.0.0", 0)


def test_a_port_in_use_is_refused_naming_the_option():
    import types

    run = types.SimpleNamespace(feed=types.SimpleNamespace(spec="synthetic"), control=None,
                                vision=None)  # fmt: skip
    first = FoxgloveStream("127.0.0.1:0")
    first.attach(run)
    try:
        with pytest.raises(OSError, match=f"--foxglove-address 127.0.0.1:{first.port}"):
            FoxgloveStream(f"127.0.0.1:{first.port}").attach(run)
    finally:
        first.detach({})
