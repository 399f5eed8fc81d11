"""Topics and message types of an smvs bag; the typestore that serializes them.

Standard ROS 2 types where they fit (``sensor_msgs/msg/JointState``,
``geometry_msgs/msg/PoseStamped``); the project's own types are defined once, in the ``.msg``
files next to this module (package ``smvs_msgs``), and registered from that text.
"""

from __future__ import annotations

import functools
from importlib import resources
from typing import Any

import numpy as np

from ..core.spatial import Array
from ..errors import InputError

__all__ = [
    "FEATURE_TOPIC",
    "FEATURE_TOPICS",
    "FRAME_F",
    "IMAGE_TOPICS",
    "JOINT_NAMES",
    "PROJECT_TYPES",
    "REALTIME_TOPICS",
    "SERVO_TOPIC",
    "TOPICS",
    "compressed_image",
    "example_message",
    "msgdef",
    "pose_stamped",
    "stamp",
    "typestore",
]

JOINT_NAMES = ("a1", "a2", "a3", "a4", "a5", "a6")
FRAME_F = "F"  # robot base frame of the paper (conventions §2)
PROJECT_TYPES = ("ServoState", "ImagePoints", "RunInfo", "FrameInfo", "FeatureState")

# topic -> message type
TOPICS: dict[str, str] = {
    "/smvs/run": "smvs_msgs/msg/RunInfo",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/servo/state": "smvs_msgs/msg/ServoState",
    "/camera/pose": "geometry_msgs/msg/PoseStamped",
    "/target/pose": "geometry_msgs/msg/PoseStamped",
    "/camera/points": "smvs_msgs/msg/ImagePoints",
}

# a simulated run beyond the paper's PBVS with a fixed u+ (IBVS features, nf != 6, or an
# adaptive switching gain, docs/beyond.md): /servo/features in place of /servo/state, the other
# topics as TOPICS; a PBVS fixed-gain run (either mount) keeps TOPICS exactly
SERVO_TOPIC, FEATURE_TOPIC = "/servo/state", "/servo/features"
FEATURE_TOPICS: dict[str, str] = {
    "/smvs/run": "smvs_msgs/msg/RunInfo",
    "/joint_states": "sensor_msgs/msg/JointState",
    FEATURE_TOPIC: "smvs_msgs/msg/FeatureState",
    "/camera/pose": "geometry_msgs/msg/PoseStamped",
    "/target/pose": "geometry_msgs/msg/PoseStamped",
    "/camera/points": "smvs_msgs/msg/ImagePoints",
}

# a real-time run (smvs run) also logs, per control step, the camera frame it used
REALTIME_TOPICS: dict[str, str] = {
    **TOPICS,
    "/camera/frame_info": "smvs_msgs/msg/FrameInfo",
}


# smvs run --log-images: the camera frames the vision loop used, stamped with their capture time
IMAGE_TOPICS: dict[str, str] = {"/camera/image": "sensor_msgs/msg/CompressedImage"}
JPEG_QUALITY = 90  # of --log-images and the Foxglove stream's frames


def msg_text(name: str) -> str:
    """The ``.msg`` text of a project type shipped with the package."""
    return (resources.files("smvs_cli.bag") / "msg" / f"{name}.msg").read_text()


@functools.cache
def typestore() -> Any:
    """ROS 2 Humble typestore with the project's types registered (built once per process)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name in PROJECT_TYPES:
        types.update(get_types_from_msg(msg_text(name), f"smvs_msgs/msg/{name}"))
    store.register(types)
    return store


def msgdef(msgtype: str) -> str:
    """The full ``ros2msg`` definition of ``msgtype`` with its dependencies, as a bag carries it."""
    text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return str(text)


def stamp(t_ns: int) -> Any:
    T = typestore().types["builtin_interfaces/msg/Time"]
    return T(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def header(t_ns: int, frame_id: str = "") -> Any:
    return typestore().types["std_msgs/msg/Header"](stamp=stamp(t_ns), frame_id=frame_id)


def quaternion_from_rotation(R: Array) -> Array:
    """Unit quaternions (x, y, z, w) of rotation matrices R (..., 3, 3), w >= 0."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack(
        [
            np.stack(
                [
                    R[..., 2, 1] - R[..., 1, 2],
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 1, 0] - R[..., 0, 1],
                    1.0 + tr,
                ],
                axis=-1,
            ),
            np.stack(
                [
                    1.0 + m00 - m11 - m22,
                    R[..., 0, 1] + R[..., 1, 0],
                    R[..., 0, 2] + R[..., 2, 0],
                    R[..., 2, 1] - R[..., 1, 2],
                ],
                axis=-1,
            ),
            np.stack(
                [
                    R[..., 0, 1] + R[..., 1, 0],
                    1.0 - m00 + m11 - m22,
                    R[..., 1, 2] + R[..., 2, 1],
                    R[..., 0, 2] - R[..., 2, 0],
                ],
                axis=-1,
            ),
            np.stack(
                [
                    R[..., 0, 2] + R[..., 2, 0],
                    R[..., 1, 2] + R[..., 2, 1],
                    1.0 - m00 - m11 + m22,
                    R[..., 1, 0] - R[..., 0, 1],
                ],
                axis=-1,
            ),
        ],
        axis=-2,
    )  # (..., 4 candidates, 4)
    pick = np.argmax(np.stack([tr, m00, m11, m22], axis=-1), axis=-1)
    q = np.take_along_axis(cand, pick[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def rotation_from_quaternion(q: Array) -> Array:
    """Rotation matrices (..., 3, 3) of quaternions (x, y, z, w)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def pose_stamped(t_ns: int, p: Array, quat: Array, frame_id: str = FRAME_F) -> Any:
    """``geometry_msgs/msg/PoseStamped`` from a position (m) and a quaternion (x, y, z, w)."""
    ts = typestore().types
    P, Pt, Q = (
        ts["geometry_msgs/msg/Pose"],
        ts["geometry_msgs/msg/Point"],
        ts["geometry_msgs/msg/Quaternion"],
    )
    return ts["geometry_msgs/msg/PoseStamped"](
        header=header(t_ns, frame_id),
        pose=P(
            position=Pt(x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=Q(x=float(quat[0]), y=float(quat[1]), z=float(quat[2]), w=float(quat[3])),
        ),
    )


def joint_state(t_ns: int, q: Array, qd: Array) -> Any:
    return typestore().types["sensor_msgs/msg/JointState"](
        header=header(t_ns),
        name=list(JOINT_NAMES),
        position=np.ascontiguousarray(q, dtype=np.float64),
        velocity=np.ascontiguousarray(qd, dtype=np.float64),
        effort=np.zeros(0, dtype=np.float64),
    )


def servo_state(t_ns: int, **fields: Any) -> Any:
    """``smvs_msgs/msg/ServoState``; 6-vectors as float64 arrays."""
    T = typestore().types["smvs_msgs/msg/ServoState"]
    vec = {
        k: np.ascontiguousarray(v, dtype=np.float64) for k, v in fields.items() if not _scalar(v)
    }
    rest = {k: v for k, v in fields.items() if _scalar(v)}
    return T(header=header(t_ns), **vec, **rest)


def feature_state(t_ns: int, **fields: Any) -> Any:
    """``smvs_msgs/msg/FeatureState``; vectors as float64 arrays (nf wide, or 6 for the pose
    error and the joint quantities)."""
    T = typestore().types["smvs_msgs/msg/FeatureState"]
    vec = {
        k: np.ascontiguousarray(v, dtype=np.float64) for k, v in fields.items() if not _scalar(v)
    }
    rest = {k: v for k, v in fields.items() if _scalar(v)}
    return T(header=header(t_ns), **vec, **rest)


def _scalar(v: Any) -> bool:
    return isinstance(v, str | float | int)


def image_points(t_ns: int, u: Array, v: Array) -> Any:
    return typestore().types["smvs_msgs/msg/ImagePoints"](
        header=header(t_ns, "camera"),
        u=np.ascontiguousarray(u, dtype=np.float64),
        v=np.ascontiguousarray(v, dtype=np.float64),
    )


def frame_info(
    t_ns: int, index: int, vision_step: int, age_s: float, late: bool, source: str
) -> Any:
    """``smvs_msgs/msg/FrameInfo``: stamp = the frame's capture time."""
    return typestore().types["smvs_msgs/msg/FrameInfo"](
        header=header(t_ns, "camera"),
        index=int(index),
        vision_step=int(vision_step),
        age_s=float(age_s),
        late=bool(late),
        source=source,
    )


def compressed_image(
    t_ns: int, image: Array, quality: int = JPEG_QUALITY, frame_id: str = "camera"
) -> Any:
    """``sensor_msgs/msg/CompressedImage`` (format ``jpeg``) of an 8-bit gray or BGR image."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.asarray(image), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"cannot encode a {np.asarray(image).shape} image as JPEG")
    return typestore().types["sensor_msgs/msg/CompressedImage"](
        header=header(t_ns, frame_id), format="jpeg", data=np.asarray(buf, dtype=np.uint8).ravel()
    )


def decode_image(msg: Any) -> Array:
    """The 8-bit gray image of a ``CompressedImage`` (any format OpenCV reads)."""
    import cv2

    img = cv2.imdecode(np.frombuffer(bytes(msg.data), dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"cannot decode a {msg.format!r} image of {len(msg.data)} bytes")
    return np.asarray(img)


def run_info(
    t_ns: int, version: str, command_line: str, label: str, config_json: str, summary_json: str
) -> Any:
    return typestore().types["smvs_msgs/msg/RunInfo"](
        header=header(t_ns),
        software_version=version,
        command_line=command_line,
        label=label,
        config_json=config_json,
        summary_json=summary_json,
    )


def example_message(msgtype: str) -> Any:
    """A valid message of each known type, serialized once before a loop to warm up rosbags'
    generated code."""
    z = np.zeros(6)
    if msgtype == "sensor_msgs/msg/JointState":
        return joint_state(0, z, z)
    if msgtype == "geometry_msgs/msg/PoseStamped":
        return pose_stamped(0, z[:3], np.array([0.0, 0.0, 0.0, 1.0]))
    if msgtype == "smvs_msgs/msg/ImagePoints":
        return image_points(0, z[:4], z[:4])
    if msgtype == "smvs_msgs/msg/FrameInfo":
        return frame_info(0, 0, 0, 0.0, False, "")
    if msgtype == "smvs_msgs/msg/RunInfo":
        return run_info(0, "", "", "", "{}", "{}")
    if msgtype == "sensor_msgs/msg/CompressedImage":
        return compressed_image(0, np.zeros((8, 8), dtype=np.uint8))
    if msgtype == "smvs_msgs/msg/ServoState":
        return servo_state(
            0,
            controller="",
            jacobian="",
            command_kind="",
            s=z,
            s_ref=z,
            e=z,
            ed=z,
            edd=z,
            phi=z,
            command=z,
            command_integral=z,
            qdd=z,
            u_plus=0.0,
        )
    if msgtype == "smvs_msgs/msg/FeatureState":
        z8 = np.zeros(8)
        return feature_state(
            0,
            controller="",
            jacobian="",
            command_kind="",
            features="",
            mount="",
            gain_kind="",
            s=z8,
            s_ref=z8,
            e=z8,
            ed=z8,
            edd=z8,
            phi=z8,
            gain=z8,
            pose_e=z,
            command=z,
            command_integral=z,
            qdd=z,
        )
    raise InputError(f"no example message for type {msgtype!r}")
