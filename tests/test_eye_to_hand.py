"""Eye-to-hand PBVS end to end (docs/beyond.md): a fixed camera, the target on the flange."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from smvs_cli.cli.main import app
from smvs_cli.config import ErrorsConfig, load_task, replace_task
from smvs_cli.core.robot import fk
from smvs_cli.core.spatial import compact_to_matrix, inv_se3
from smvs_cli.errors import InputError
from smvs_cli.sim import simulate
from smvs_cli.sim.scenario import build_scenario, desired_camera_pose


def _cfg(task: str, **changes: object):
    return replace_task(load_task(task), **changes)


def test_ideal_eye_to_hand_moves_the_robot_as_eye_in_hand() -> None:
    """With the target where the camera was (eMo = inv(cMe), the webcam's non-trivial cMe)
    the desired target pose is the desired camera pose: the same q(t) to rounding."""
    base = {"duration_s": 1.0, "camera": "webcam"}
    cfgs = [_cfg("tracking", **base), _cfg("tracking", **base, mount="eye-to-hand")]
    r = simulate(cfgs)
    assert np.abs(r.q_rad[0] - r.q_rad[1]).max() < 1e-12  # rad


def test_target_reaches_its_desired_pose_with_an_offset_on_the_flange() -> None:
    """Positioning with eMo 5 cm off the flange axis and turned: the recorded e is the pose of
    the target frame (not the flange) in F_M_O*, and it decays (five time constants of Ka)."""
    eth = dataclasses.replace(
        load_task("positioning").eye_to_hand, target_on_flange=(0.05, 0.0, 0.1, 0.0, 0.3, 0.0)
    )
    cfg = _cfg("positioning", mount="eye-to-hand", eye_to_hand=eth, controller="cont-vel")
    r = simulate([cfg])
    sc = r.scenarios[0]
    F_M_E = fk(sc.true_robot, r.q_rad[0, -1])
    F_M_O = F_M_E @ compact_to_matrix(eth.target_on_flange)
    F_M_Ostar = desired_camera_pose(sc, np.array(r.t_s[-1]))[0]
    rel = inv_se3(F_M_Ostar) @ F_M_O
    assert np.allclose(rel[:3, 3], r.e[0, -1, :3], atol=1e-12)  # m
    e0, e1 = np.linalg.norm(r.e[0, 0]), np.linalg.norm(r.e[0, -1])
    assert e1 < 0.01 * e0  # exp(-25 s / 5 s) = 0.0067 of the initial error
    assert np.linalg.norm(F_M_E[:3, 3] - F_M_Ostar[:3, 3]) > 0.05  # m: the offset is there


def test_default_camera_looks_at_the_desired_target_from_half_a_metre() -> None:
    sc = build_scenario(_cfg("tracking", mount="eye-to-hand"))
    assert sc.F_M_C_true is not None
    F_M_Ostar0 = desired_camera_pose(sc, np.array(0.0))[0]
    cMo = inv_se3(sc.F_M_C_true) @ F_M_Ostar0
    assert np.allclose(cMo[:3, 3], [0, 0, 0.5], atol=1e-12)  # m: on the optical axis
    assert cMo[2, 2] < -0.999  # the target's z axis faces the camera


def test_camera_pose_error_folded_into_the_model_base() -> None:
    """The model's predicted o*M_o through the folded base equals the direct chain
    inv(cMo*) inv(F_M_C_model) F_M_E_model eMo_model, cMo* = inv(F_M_C) F_M_O* (the
    desired pose given in the camera frame)."""
    err = ErrorsConfig(mde=0.05, mre=0.35)
    sc = build_scenario(_cfg("tracking", mount="eye-to-hand", errors=err))
    assert sc.F_M_C_model is not None and sc.F_M_C_true is not None
    assert np.abs(sc.F_M_C_model - sc.F_M_C_true).max() > 0.01  # the camera's error is there
    q = np.array([0.1, 0.2, -1.0, 0.1, -0.5, -1.4])
    F_M_Ostar = desired_camera_pose(sc, np.array(2.0))[0]
    eMo_model = inv_se3(sc.cMe_model)
    folded = inv_se3(F_M_Ostar) @ fk(sc.model_robot, q) @ eMo_model
    unfolded_model = build_scenario(_cfg("tracking", errors=ErrorsConfig(dhe=0.0))).model_robot
    F_M_E_model = fk(unfolded_model, q)  # dhe = 0: the model chain is the true chain
    cMo_star = inv_se3(sc.F_M_C_true) @ F_M_Ostar
    direct = inv_se3(cMo_star) @ inv_se3(sc.F_M_C_model) @ F_M_E_model @ eMo_model
    assert np.allclose(folded, direct, atol=1e-12)  # m and rotation entries


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"features": "ibvs", "mount": "eye-to-hand"}, "features/mount"),
        ({"features": "ibvs", "jacobian": "adjsat"}, "adj(J J^T) = 0"),
        ({"controller": "cont-vel", "switching_gain": "adaptive"}, "sliding-mode law"),
    ],
)
def test_combinations_not_built_are_refused(changes: dict[str, object], words: str) -> None:
    base = load_task("tracking")
    if "switching_gain" in changes:
        changes = {
            **changes,
            "switching_gain": dataclasses.replace(base.switching_gain, kind="adaptive"),
        }
    with pytest.raises(InputError, match=re.escape(words)):
        replace_task(base, **changes)


def test_ibvs_and_adaptive_refused_until_the_kernel_runs_them() -> None:
    base = load_task("tracking")
    with pytest.raises(InputError, match="not in the compiled simulator"):
        build_scenario(replace_task(base, features="ibvs"))
    adaptive = dataclasses.replace(base.switching_gain, kind="adaptive")
    with pytest.raises(InputError, match="not in the compiled simulator"):
        build_scenario(replace_task(base, switching_gain=adaptive))


def test_cli_mount_eye_to_hand_summary() -> None:
    argv = ["simulate", "tracking", "--mount", "eye-to-hand", "--duration", "0.05"]
    res = CliRunner().invoke(app, [*argv, "--summary-json", "-"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output)
    assert summary["mount"] == "eye-to-hand" and summary["features"] == "pbvs"
    assert summary["e_norm_max"] < 1e-3  # mixed m/rad norm, 50 ms of the ideal tracking task
