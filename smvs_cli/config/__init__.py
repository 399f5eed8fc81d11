"""YAML configuration -> frozen dataclasses, with errors that name the file and the key.

One schema mechanism (:mod:`.schema`) for every config: each field declares its constraints;
unknown keys are rejected (a misspelled gain must never fall back to a default silently).
Schemas: :mod:`.task` (simulated tasks), :mod:`.devices` (robot, camera, target), :mod:`.rsi`
(RSI), :mod:`.realtime` (real-time runs); :mod:`.files` finds and reads the YAML files.
"""

from __future__ import annotations

from .devices import (
    CameraConfig,
    DHConfig,
    LimitsConfig,
    RobotConfig,
    TargetConfig,
    load_camera,
    load_robot,
    load_target,
)
from .files import MAX_CONFIG_BYTES, config_dir, data_dir, load_yaml, resolve_config_path
from .schema import ConfigError, Key, Spec, cut, from_mapping, show, validate
from .task import (
    CE_LEVELS,
    CONTROLLERS,
    DEPTHS,
    FEATURES,
    GAIN_KINDS,
    INITIAL_STATES,
    JACOBIANS,
    MOUNTS,
    TASKS,
    TRAJECTORIES,
    ErrorsConfig,
    EyeToHandConfig,
    GainsConfig,
    IbvsConfig,
    JacobianParams,
    SwitchingGainConfig,
    TaskConfig,
    TrajectoryConfig,
    check_errors,
    load_task,
    replace_task,
    validate_task,
)

__all__ = [
    "CE_LEVELS",
    "CONTROLLERS",
    "DEPTHS",
    "FEATURES",
    "GAIN_KINDS",
    "INITIAL_STATES",
    "JACOBIANS",
    "MAX_CONFIG_BYTES",
    "MOUNTS",
    "TASKS",
    "TRAJECTORIES",
    "CameraConfig",
    "ConfigError",
    "DHConfig",
    "ErrorsConfig",
    "EyeToHandConfig",
    "GainsConfig",
    "IbvsConfig",
    "JacobianParams",
    "Key",
    "LimitsConfig",
    "RobotConfig",
    "Spec",
    "SwitchingGainConfig",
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
    "replace_task",
    "resolve_config_path",
    "show",
    "validate",
    "validate_task",
]
