"""YAML configuration -> frozen dataclasses, with errors that name the file and the key.

Unknown keys are rejected: a misspelled gain must never fall back to a default silently.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

import yaml

from ..errors import InputError

__all__ = [
    "CameraConfig",
    "ConfigError",
    "DHConfig",
    "ErrorsConfig",
    "GainsConfig",
    "JacobianParams",
    "LimitsConfig",
    "RobotConfig",
    "TargetConfig",
    "TaskConfig",
    "TrajectoryConfig",
    "check_errors",
    "config_dir",
    "cut",
    "data_dir",
    "from_mapping",
    "load_camera",
    "load_robot",
    "load_target",
    "load_task",
    "load_yaml",
    "resolve_config_path",
    "show",
]


class ConfigError(InputError):
    """A configuration file or value is wrong; the message names file, key and value."""


# ----------------------------------------------------------------------------- schema


@dataclasses.dataclass(frozen=True)
class DHConfig:
    d_m: tuple[float, ...]
    a_m: tuple[float, ...]
    alpha_rad: tuple[float, ...]
    offset_rad: tuple[float, ...]


@dataclasses.dataclass(frozen=True)
class LimitsConfig:
    q_min_deg: tuple[float, ...]
    q_max_deg: tuple[float, ...]
    qd_max_deg_s: tuple[float, ...]
    qdd_max_deg_s2: tuple[float, ...]


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    name: str
    dh: DHConfig
    base_height_m: float
    limits: LimitsConfig


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    name: str
    fx_px: float
    fy_px: float
    u0_px: float
    v0_px: float
    width_px: int
    height_px: int
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    cMe: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # plumb_bob: OpenCV's standard model (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [tx ty]]]], so
    # also ROS rational_polynomial); equidistant: cv2.fisheye (k1 k2 k3 k4)
    distortion_model: str = "plumb_bob"


@dataclasses.dataclass(frozen=True)
class TargetConfig:
    name: str
    points_m: tuple[tuple[float, ...], ...]
    dot_diameter_m: float = 0.02
    screen_size_m: tuple[float, ...] = (0.3, 0.3)


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """Target motion. ``kind``: static | ellipse | circle."""

    kind: str = "static"
    # static: either the object pose F_M_O, or the desired camera pose F_M_C* (then
    # F_M_O = F_M_C* cstar_M_o). Compact notation.
    pose: tuple[float, ...] | None = None
    desired_camera_pose: tuple[float, ...] | None = None
    # circle (Sec 11): radius, trapezoidal angular speed profile.
    radius_m: float = 0.085
    omega_rad_s: float = 0.1
    alpha_rad_s2: float = 1.0
    # circle: the object pose at t = 0 (compact notation); the circle lies in its xy plane.
    start_pose: tuple[float, ...] | None = None


@dataclasses.dataclass(frozen=True)
class GainsConfig:
    ka: float
    kj2: float
    kj1: float | None = None

    @property
    def kj1_value(self) -> float:
        return 3.0 * math.sqrt(self.kj2) if self.kj1 is None else self.kj1


@dataclasses.dataclass(frozen=True)
class JacobianParams:
    dls_lambda: float = 1e-3
    adjsat_epsilon: float = 1e12
    svd_tol: float = 1e-6


@dataclasses.dataclass(frozen=True)
class ErrorsConfig:
    """Modeling errors of Sec 10.3 (conventions §6). All zero: the ideal case."""

    ce: float = 0.0
    te: float = 0.0
    mde: float = 0.0
    mre: float = 0.0
    dhe: float = 0.0
    qe: float = 0.0
    je: float = 0.0

    def nonzero(self) -> dict[str, float]:
        return {k: v for k, v in dataclasses.asdict(self).items() if v != 0.0}


CONTROLLERS = ("smc-acc", "smc-jerk", "smc-vel", "cont-vel", "cont-acc")
JACOBIANS = ("pinv", "transpose", "dls", "adjsat", "svd")
TASKS = ("positioning", "tracking")
TRAJECTORIES = ("static", "ellipse", "circle")
CE_LEVELS = ("robot", "command")


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    task: str
    robot: str
    camera: str
    target: str
    ts_s: float
    duration_s: float
    q0_rad: tuple[float, ...]
    cstar_M_o: tuple[float, ...]
    trajectory: TrajectoryConfig
    gains: GainsConfig
    u_plus: dict[str, float]
    controller: str = "smc-acc"
    jacobian: str = "pinv"
    jacobian_params: JacobianParams = dataclasses.field(default_factory=JacobianParams)
    refine_q0: bool = False
    initial_state: str = "rest"
    errors: ErrorsConfig = dataclasses.field(default_factory=ErrorsConfig)
    # Where the low-level error ce acts: "robot" (default) on the signal the robot executes,
    # joint velocity (59) for smc-acc/cont-vel/smc-vel, joint acceleration (60) for
    # smc-jerk/cont-acc; "command": on each law's own commanded signal (conventions §6).
    ce_level: str = "robot"


# ----------------------------------------------------------------------------- loading


def _shipped_dir(name: str) -> Path:
    """``name``/ inside the wheel (``smvs_cli/_name``) or beside the package in a checkout."""
    pkg = Path(str(resources.files("smvs_cli")))
    for candidate in (pkg / f"_{name}", pkg.parent / name):
        if candidate.is_dir():
            return candidate
    raise ConfigError(f"cannot find the shipped {name}/ folder (broken install?)")


def config_dir() -> Path:
    """The shipped ``configs/`` folder: inside the wheel, or the repository's in a checkout."""
    return _shipped_dir("configs")


def data_dir() -> Path:
    """The shipped ``data/`` folder (reference values)."""
    return _shipped_dir("data")


def resolve_config_path(name_or_path: str | Path, kind: str) -> Path:
    """A path to a YAML file, or the name of a shipped one under ``configs/<kind>/``."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise ConfigError(f"{p}: no such config file")
        return p
    shipped = config_dir() / kind / f"{name_or_path}.yaml"
    if not shipped.is_file():
        avail = sorted(f.stem for f in (config_dir() / kind).glob("*.yaml"))
        raise ConfigError(
            f"unknown {kind} config {str(name_or_path)!r} (shipped: {', '.join(avail)})"
        )
    return shipped


MAX_CONFIG_BYTES = 4 << 20  # a config file is a few KB; a bigger one is not a config


class _NoAliasLoader(yaml.SafeLoader):
    """SafeLoader that refuses aliases (``*name``): a few hundred bytes of nested aliases
    expand to gigabytes (the "billion laughs"); no config needs them."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None,
                None,
                f"alias *{event.anchor} refused: no aliases in a config file",
                event.start_mark,
            )
        return super().compose_node(parent, index)


def cut(text: str, limit: int = 200) -> str:
    """``text`` cut to about ``limit`` characters, for error messages."""
    return text if len(text) <= limit else text[:limit] + "..."


def show(value: Any, limit: int = 200) -> str:
    """``repr(value)`` cut to about ``limit`` characters, for error messages."""
    return cut(repr(value), limit)


def load_yaml(path: Path) -> dict[str, Any]:
    """A YAML file whose top level is a mapping with string keys; ConfigError names the file."""
    try:
        if path.stat().st_size > MAX_CONFIG_BYTES:
            raise ConfigError(
                f"{path}: {path.stat().st_size} bytes, larger than a config file can be "
                f"({MAX_CONFIG_BYTES} bytes)"
            )
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not a text (UTF-8) YAML file (byte {exc.start} is {raw[exc.start]:#04x})"
        ) from None
    if "\0" in text:
        raise ConfigError(f"{path}: not a text YAML file (it contains NUL bytes)")
    try:
        data = yaml.load(text, Loader=_NoAliasLoader)
    except yaml.YAMLError as exc:
        msg = " ".join(str(exc).replace('in "<unicode string>", ', "").split())
        raise ConfigError(f"{path}: not valid YAML: {cut(msg, 300)}") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid YAML: nested too deeply") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    _check_keys(data, f"{path}:")
    return data


def _check_keys(data: dict[Any, Any], where: str) -> None:
    for k in data:
        if not isinstance(k, str):
            raise ConfigError(f"{where} key {show(k)}: keys must be strings")


T = TypeVar("T")


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            if type(None) in get_args(tp):
                return None
            raise ConfigError(f"{where}: must not be null")
        return _convert(args[0], value, where)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {show(value)}")
        return from_mapping(typing.cast(type, tp), value, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {show(value)}")
        try:
            number = float(value)
        except OverflowError:  # an integer beyond the float range
            number = math.inf
        if not math.isfinite(number):
            raise ConfigError(f"{where}: must be finite, got {show(value)}")
        return number
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {show(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {show(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {show(value)}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {show(value)}")
        inner = get_args(tp)[0]
        return tuple(_convert(inner, v, f"{where}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {show(value)}")
        kt, vt = get_args(tp)
        return {_convert(kt, k, where): _convert(vt, v, f"{where}.{k}") for k, v in value.items()}
    raise ConfigError(f"{where}: unsupported type {tp!r}")  # pragma: no cover


def from_mapping(cls: type[T], data: dict[str, Any], where: str) -> T:
    """Build the frozen dataclass ``cls`` from ``data``; ``where`` prefixes error messages."""
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    _check_keys(data, where)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {show(unknown[0])} (expected one of: {', '.join(fields)})"
        )
    kwargs = {}
    for name, f in fields.items():
        key = f"{where}.{name}" if where and not where.endswith(":") else f"{where} {name}"
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], key.strip())
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{key.strip()}: missing required key")
    return cls(**kwargs)


def _check_len(where: str, values: tuple[float, ...], n: int) -> None:
    if len(values) != n:
        raise ConfigError(f"{where}: expected {n} values, got {len(values)}")


def load_robot(name_or_path: str | Path = "kr6r900sixx") -> RobotConfig:
    path = resolve_config_path(name_or_path, "robot")
    cfg = from_mapping(RobotConfig, load_yaml(path), f"{path}:")
    for fld in dataclasses.fields(DHConfig):
        _check_len(f"{path}: dh.{fld.name}", getattr(cfg.dh, fld.name), 6)
    for fld in dataclasses.fields(LimitsConfig):
        _check_len(f"{path}: limits.{fld.name}", getattr(cfg.limits, fld.name), 6)
    # a robot arm: lengths within 10 m, angles within 2 pi, limits ordered and positive
    for key, bound, unit in (
        ("d_m", 10.0, "m"),
        ("a_m", 10.0, "m"),
        ("alpha_rad", 2 * math.pi, "rad"),
        ("offset_rad", 2 * math.pi, "rad"),
    ):
        _check_within(f"{path}: dh.{key}", getattr(cfg.dh, key), bound, unit)
    _check_within(f"{path}: base_height_m", (cfg.base_height_m,), 10.0, "m")
    lim = cfg.limits
    _check_within(f"{path}: limits.q_min_deg", lim.q_min_deg, 720.0, "deg")
    _check_within(f"{path}: limits.q_max_deg", lim.q_max_deg, 720.0, "deg")
    for i in range(6):
        if not lim.q_min_deg[i] < lim.q_max_deg[i]:
            raise ConfigError(
                f"{path}: limits: A{i + 1} q_min_deg {lim.q_min_deg[i]} is not below q_max_deg "
                f"{lim.q_max_deg[i]}"
            )
    for key in ("qd_max_deg_s", "qdd_max_deg_s2"):
        for i, v in enumerate(getattr(lim, key)):
            if not 0 < v <= 1e5:
                raise ConfigError(f"{path}: limits.{key}[{i}]: expected 0 < value <= 1e5, got {v}")
    return cfg


def _check_within(where: str, values: tuple[float, ...], bound: float, unit: str) -> None:
    for i, v in enumerate(values):
        if not abs(v) <= bound:
            idx = f"[{i}]" if len(values) > 1 else ""
            raise ConfigError(f"{where}{idx}: must be within +-{bound:.4g} {unit}, got {v}")


def load_camera(name_or_path: str | Path = "sim") -> CameraConfig:
    """A shipped camera name or a camera file: our YAML, an OpenCV calibration file (YAML or
    XML, ``cv2.FileStorage``) or a ROS camera_info YAML (see ``smvs_cli.vision.camera``)."""
    from ..vision import camera as calib  # the foreign formats; OpenCV only for OpenCV files

    p = Path(name_or_path)
    if p.suffix.lower() == ".xml" and not p.is_file():
        raise ConfigError(f"{p}: no such camera or calibration file")
    path = resolve_config_path(name_or_path, "camera")
    if calib.file_kind(path) == "opencv":
        return calib.load_opencv_calibration(path)
    data = load_yaml(path)
    if calib.file_kind(path, data) == "ros":
        return calib.load_ros_camera_info(path, data)
    cfg = from_mapping(CameraConfig, data, f"{path}:")
    _check_len(f"{path}: cMe", cfg.cMe, 6)
    return calib.check_camera(cfg, path)


def load_target(name_or_path: str | Path = "sim_square") -> TargetConfig:
    path = resolve_config_path(name_or_path, "target")
    cfg = from_mapping(TargetConfig, load_yaml(path), f"{path}:")
    if not 4 <= len(cfg.points_m) <= 100:
        raise ConfigError(f"{path}: points_m: expected 4..100 points, got {len(cfg.points_m)}")
    for i, p in enumerate(cfg.points_m):
        _check_len(f"{path}: points_m[{i}]", p, 3)
        _check_within(f"{path}: points_m[{i}]", p, 100.0, "m")
    if not 0 < cfg.dot_diameter_m <= 10.0:
        raise ConfigError(
            f"{path}: dot_diameter_m: expected 0 < value <= 10 m, got {cfg.dot_diameter_m}"
        )
    _check_len(f"{path}: screen_size_m", cfg.screen_size_m, 2)
    for i, v in enumerate(cfg.screen_size_m):
        if not 0 < v <= 100.0:
            raise ConfigError(f"{path}: screen_size_m[{i}]: expected 0 < value <= 100 m, got {v}")
    return cfg


def check_errors(errors: ErrorsConfig, where: str) -> ErrorsConfig:
    """The modeling errors' ranges; ``where`` prefixes the key in messages (``file: errors.``,
    ``--error ``)."""
    for key in ("ce", "te", "dhe", "je"):
        val = getattr(errors, key)
        if not -1.0 < val < 10.0:  # (also False for NaN)
            raise ConfigError(f"{where}{key}: relative error out of range -1..10, got {val}")
    for key, bound, unit in (("mde", 1.0, "m"), ("mre", math.pi, "rad"), ("qe", math.pi, "rad")):
        val = getattr(errors, key)
        if not abs(val) <= bound:  # (also False for NaN)
            raise ConfigError(
                f"{where}{key}: must be a finite number within +-{bound:.4g} {unit}, got {val}"
            )
    return errors


def validate_task(cfg: TaskConfig, where: str) -> TaskConfig:
    """Check the values of a task config (names, signs, lengths)."""
    if cfg.task not in TASKS:
        raise ConfigError(
            f"{where} task: unknown task {show(cfg.task)} (one of {', '.join(TASKS)})"
        )
    if cfg.controller not in CONTROLLERS:
        raise ConfigError(
            f"{where} controller: unknown controller {show(cfg.controller)} "
            f"(one of {', '.join(CONTROLLERS)})"
        )
    if cfg.jacobian not in JACOBIANS:
        raise ConfigError(
            f"{where} jacobian: unknown Jacobian map {show(cfg.jacobian)} "
            f"(one of {', '.join(JACOBIANS)})"
        )
    if cfg.trajectory.kind not in TRAJECTORIES:
        raise ConfigError(
            f"{where} trajectory.kind: unknown trajectory {show(cfg.trajectory.kind)} "
            f"(one of {', '.join(TRAJECTORIES)})"
        )
    if not cfg.ts_s > 0:
        raise ConfigError(f"{where} ts_s: sampling time must be > 0 s, got {cfg.ts_s}")
    if not cfg.duration_s > 0:
        raise ConfigError(f"{where} duration_s: must be > 0 s, got {cfg.duration_s}")
    if cfg.duration_s / cfg.ts_s > 5e7:
        raise ConfigError(
            f"{where} duration_s/ts_s: more than 5e7 steps ({cfg.duration_s / cfg.ts_s:.3g})"
        )
    for key in ("ka", "kj2"):
        if not getattr(cfg.gains, key) > 0:
            raise ConfigError(f"{where} gains.{key}: must be > 0, got {getattr(cfg.gains, key)}")
    if cfg.gains.kj1 is not None and not cfg.gains.kj1 > 0:
        raise ConfigError(f"{where} gains.kj1: must be > 0, got {cfg.gains.kj1}")
    for k, v in cfg.u_plus.items():
        if k not in JACOBIANS:
            raise ConfigError(f"{where} u_plus: unknown Jacobian map {show(k)}")
        if not v > 0:
            raise ConfigError(f"{where} u_plus.{k}: switching gain must be > 0, got {v}")
    if cfg.ce_level not in CE_LEVELS:
        raise ConfigError(
            f"{where} ce_level: must be one of {', '.join(CE_LEVELS)}, got {show(cfg.ce_level)}"
        )
    if cfg.initial_state not in ("rest", "sliding"):
        raise ConfigError(
            f"{where} initial_state: must be 'rest' or 'sliding', got {show(cfg.initial_state)}"
        )
    _check_len(f"{where} q0_rad", cfg.q0_rad, 6)
    _check_len(f"{where} cstar_M_o", cfg.cstar_M_o, 6)
    check_errors(cfg.errors, f"{where} errors.")
    tr = cfg.trajectory
    if tr.kind == "static" and (tr.pose is None) == (tr.desired_camera_pose is None):
        raise ConfigError(
            f"{where} trajectory: a static target needs exactly one of 'pose' or "
            "'desired_camera_pose'"
        )
    for key in ("pose", "desired_camera_pose", "start_pose"):
        val = getattr(tr, key)
        if val is not None:
            _check_len(f"{where} trajectory.{key}", val, 6)
            _check_within(f"{where} trajectory.{key}", val, 1e3, "(m, rad)")
    _check_within(f"{where} q0_rad", cfg.q0_rad, 2 * math.pi, "rad")
    _check_within(f"{where} cstar_M_o", cfg.cstar_M_o, 1e3, "(m, rad)")
    for key, high, unit in (
        ("radius_m", 100.0, "m"),
        ("omega_rad_s", 100.0, "rad/s"),
        ("alpha_rad_s2", 1e4, "rad/s^2"),
    ):
        val = getattr(tr, key)
        if not 0 < val <= high:
            raise ConfigError(
                f"{where} trajectory.{key}: expected 0 < value <= {high:g} {unit}, got {val}"
            )
    return cfg


def load_task(name_or_path: str | Path) -> TaskConfig:
    """Load a task config by shipped name (``tracking``) or path, and validate it."""
    path = resolve_config_path(name_or_path, "tasks")
    cfg = from_mapping(TaskConfig, load_yaml(path), f"{path}:")
    return validate_task(cfg, f"{path}:")


def replace_task(cfg: TaskConfig, **changes: Any) -> TaskConfig:
    """A copy of ``cfg`` with ``changes``, validated again."""
    return validate_task(dataclasses.replace(cfg, **changes), "option")
