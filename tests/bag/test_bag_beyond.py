"""Bags of runs beyond the paper (docs/beyond.md): IBVS (nf = 8) and an adaptive gain go on
/servo/features (FeatureState) and read back exactly; a PBVS fixed-gain bag keeps today's
topics and message definitions; an eye-to-hand bag logs the fixed camera and the carried
target."""

import dataclasses
import hashlib
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from typer.testing import CliRunner

from smvs_cli.bag import schema
from smvs_cli.bag.reader import read_bag
from smvs_cli.bag.sim_log import write_sim_bag
from smvs_cli.cli.main import app
from smvs_cli.config import SwitchingGainConfig, load_task, replace_task
from smvs_cli.sim import SimResult, simulate

runner = CliRunner()

# sha256 of each schema's ros2msg text as a bag written before issue 15 carries it (a
# tracking bag of `smvs reproduce`): a PBVS fixed-gain bag must keep them byte for byte
PBVS_SCHEMAS = {
    "geometry_msgs/msg/PoseStamped": (
        "a80b6e20113061c6a8cbd4a5e623d7e1aa54d68deebbc3e69738ff1e502daae8"
    ),
    "sensor_msgs/msg/JointState": (
        "21767503b62d0bc29b2f4e4e9532f6e59e064b2331b9b3cb9802e923040108d8"
    ),
    "smvs_msgs/msg/ImagePoints": "2842ff9e55103065b3e16e6a54f9b1e31f4da192228dfbcfc03f9cdd5aab2f2d",
    "smvs_msgs/msg/RunInfo": "edb4508d9523e25a0391b0d694a20577355cb71a294a2efa68bee0392cd4a20c",
    "smvs_msgs/msg/ServoState": "3cc74138ccf00e10fbad2b3a0dec64934d339355a09b7340761bca58bcb522c5",
}


def _schemas(path: Path) -> tuple[dict[str, str], dict[str, str]]:
    """(topic -> type, type -> sha256 of its definition) from the file's summary."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    digests = {s.name: hashlib.sha256(s.data).hexdigest() for s in summary.schemas.values()}
    return types, digests


def test_a_pbvs_fixed_gain_bag_keeps_the_topics_and_definitions(short_bag: Path) -> None:
    types, digests = _schemas(short_bag)
    assert types == schema.TOPICS
    assert digests == PBVS_SCHEMAS


def _beyond_result(run: SimResult, rng: np.random.Generator, nf: int, **cfg: Any) -> Any:
    """``run`` (0.3 s, two scenarios) as a run beyond the paper: its first scenario's config
    (smc-jerk, the one logged) with ``cfg``, and random nf-wide e, ed, edd, phi, gain and a
    random 6-wide pose error (IBVS; PBVS: e), so that the round trip is checked on values
    no simulation fixes."""
    sc0 = run.scenarios[0]
    scs = [dataclasses.replace(sc0, cfg=replace_task(sc0.cfg, **cfg)), *run.scenarios[1:]]
    B, N = run.q_rad.shape[:2]
    fields = {f.name: getattr(run, f.name) for f in dataclasses.fields(run)}
    wide = {k: rng.normal(size=(B, N, nf)) for k in ("e", "ed", "edd", "phi")}
    return SimpleNamespace(
        **{
            **fields,
            **wide,
            "scenarios": scs,
            "gain": rng.uniform(0.01, 2.0, size=(B, N, nf)),
            "pose_e": rng.normal(size=(B, N, 6)) if cfg.get("features") == "ibvs" else wide["e"],
        }
    )


@pytest.fixture(scope="module")
def ibvs_bag(short_run: SimResult, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    res = _beyond_result(short_run, np.random.default_rng(15), 8, features="ibvs")
    path = tmp_path_factory.mktemp("beyond") / "ibvs.mcap"
    write_sim_bag(path, res, 0, command_line="smvs test")
    return path, res


def test_an_ibvs_bag_round_trips_nf_8_the_gain_and_the_pose_error(
    ibvs_bag: tuple[Path, Any],
) -> None:
    path, res = ibvs_bag
    b = read_bag(path)
    assert (b.features, b.n_features, b.gain_kind, b.mount) == ("ibvs", 8, "fixed", "eye-in-hand")
    for k in ("e", "ed", "edd", "phi", "gain"):
        assert getattr(b, k).shape == (301, 8)
        np.testing.assert_array_equal(getattr(b, k), getattr(res, k)[0])  # float64 exactly
    np.testing.assert_array_equal(b.pose_e, res.pose_e[0])
    np.testing.assert_array_equal(b.command_integral, res.qdd_rad_s2[0])  # smc-jerk: qdd
    # s = e + s*, s* the desired points' normalized coordinates: the tracking task's
    # c*M_o = [0 0 0.5 0 0 0] puts the target 0.5 m straight ahead, x* = X / (Z + 0.5)
    P = np.asarray(res.scenarios[0].target.points_m)
    s_star = np.stack([P[:, 0] / (P[:, 2] + 0.5), P[:, 1] / (P[:, 2] + 0.5)], axis=1).ravel()
    np.testing.assert_allclose(b.s - b.e, np.broadcast_to(s_star, (301, 8)), atol=1e-12)
    assert b.config["points_desired_m"] == pytest.approx(P + np.array([0.0, 0.0, 0.5]), abs=1e-12)


def test_an_ibvs_bag_decodes_with_standard_readers_from_its_own_definitions(
    ibvs_bag: tuple[Path, Any],
) -> None:
    path, res = ibvs_bag
    types, _ = _schemas(path)
    assert types == schema.FEATURE_TOPICS
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        store = get_typestore(Stores.EMPTY)
        for s in summary.schemas.values():
            store.register(get_types_from_msg(s.data.decode(), s.name))
        msgs: list[Any] = [
            store.deserialize_cdr(m.data, sch.name)
            for sch, ch, m in reader.iter_messages(topics=["/servo/features"])
            if sch is not None
        ]
    assert len(msgs) == 301
    np.testing.assert_array_equal(np.array([m.phi for m in msgs]), res.phi[0])
    assert {(m.features, m.gain_kind, m.controller) for m in msgs} == {
        ("ibvs", "fixed", "smc-jerk")
    }
    with AnyReader([path]) as r:
        n = sum(1 for conn, _, raw in r.messages() if r.deserialize(raw, conn.msgtype))
    assert n == 1 + 5 * 301


def test_bag_info_and_analyze_read_an_ibvs_bag(ibvs_bag: tuple[Path, Any]) -> None:
    path, res = ibvs_bag
    info = runner.invoke(app, ["bag", "info", str(path), "--json"])
    assert info.exit_code == 0, info.output
    topics = {t["topic"]: t["type"] for t in json.loads(info.stdout)["topics"]}
    assert topics["/servo/features"] == "smvs_msgs/msg/FeatureState"
    an = runner.invoke(app, ["analyze", str(path), "--summary-json", "-"])
    assert an.exit_code == 0, an.output
    (row,) = json.loads(an.stdout)
    assert (row["features"], row["n_features"], row["gain_kind"]) == ("ibvs", 8, "fixed")
    # ||e|| over the 8 features, e_T / e_R over the pose error (oracle: numpy on the inputs)
    assert row["e_norm_max"] == pytest.approx(np.linalg.norm(res.e[0], axis=1).max(), rel=1e-12)
    assert row["e_t_max_m"] == pytest.approx(np.abs(res.pose_e[0][:, :3]).max(), rel=1e-12)
    assert row["e_r_final_max_rad"] == pytest.approx(np.abs(res.pose_e[0][-1, 3:]).max())


def test_an_adaptive_gain_bag_round_trips_the_gain_per_component(
    short_run: SimResult, tmp_path: Path
) -> None:
    res = _beyond_result(
        short_run, np.random.default_rng(3), 6, switching_gain=SwitchingGainConfig(kind="adaptive")
    )
    path = tmp_path / "adaptive.mcap"
    write_sim_bag(path, res, 0)
    b = read_bag(path)
    assert (b.features, b.n_features, b.gain_kind) == ("pbvs", 6, "adaptive")
    np.testing.assert_array_equal(b.gain, res.gain[0])
    np.testing.assert_array_equal(b.pose_e, res.pose_e[0])
    np.testing.assert_array_equal(b.s, res.e[0])  # PBVS: s_ref = 0


def test_a_pbvs_bag_reads_the_fixed_gain_and_the_pose_error_as_e(short_bag: Path) -> None:
    b = read_bag(short_bag)
    assert (b.features, b.n_features, b.gain_kind, b.beyond) == ("pbvs", 6, "fixed", False)
    np.testing.assert_array_equal(b.pose_e, b.e)
    assert b.gain.shape == (301, 6) and set(np.unique(b.gain)) == {0.5}  # smc-jerk J^+ u+


def test_an_eye_to_hand_bag_logs_the_fixed_camera_and_the_carried_target(
    tmp_path: Path,
) -> None:
    """The paper's topics; /camera/pose constant at the fixed camera, /target/pose the
    servoed frame, the image points as OpenCV projects the target from the fixed camera."""
    import cv2

    cfg = replace_task(load_task("tracking"), duration_s=0.05, mount="eye-to-hand")
    res = simulate([cfg])
    path = tmp_path / "eth.mcap"
    write_sim_bag(path, res, 0)
    types, digests = _schemas(path)
    assert types == schema.TOPICS and digests == PBVS_SCHEMAS
    b = read_bag(path)
    sc = res.scenarios[0]
    F_M_C = np.asarray(sc.F_M_C_true)
    np.testing.assert_allclose(b.camera_p_m, np.broadcast_to(F_M_C[:3, 3], (51, 3)), atol=1e-12)
    np.testing.assert_allclose(b.camera_R[-1], F_M_C[:3, :3], atol=1e-12)
    F_M_O = res.camera_poses(0)  # the servoed frame: the target on the flange
    np.testing.assert_allclose(b.target_p_m, F_M_O[:, :3, 3], atol=1e-12)
    k = 30
    C_M_O = np.linalg.inv(F_M_C) @ F_M_O[k]
    cam = sc.camera
    K = np.array([[cam.fx_px, 0, cam.u0_px], [0, cam.fy_px, cam.v0_px], [0, 0, 1.0]])
    rvec, _ = cv2.Rodrigues(C_M_O[:3, :3])
    px, _ = cv2.projectPoints(np.asarray(sc.target.points_m), rvec, C_M_O[:3, 3], K, None)
    np.testing.assert_allclose(b.points_u_px[k], px[:, 0, 0], atol=1e-9)  # px
    np.testing.assert_allclose(b.points_v_px[k], px[:, 0, 1], atol=1e-9)
    np.testing.assert_array_equal(np.array(b.config["F_M_C_true"]), F_M_C)  # JSON exact


def test_a_feature_state_with_vectors_of_unequal_width_is_refused(
    short_run: SimResult, tmp_path: Path
) -> None:
    res = _beyond_result(short_run, np.random.default_rng(5), 8, features="ibvs")
    res.gain = res.gain[..., :6]  # 6 gains for 8 features
    path = tmp_path / "bad.mcap"
    write_sim_bag(path, res, 0)
    with pytest.raises(ValueError, match=r"bad\.mcap: /servo/features: feature vectors of"):
        read_bag(path)


def test_simulate_log_streams_an_adaptive_run_to_servo_features(tmp_path: Path) -> None:
    """The bag written while the run goes (SimBagLog, ``smvs simulate --log``) holds the
    simulator's gains K_i(t) and its e, every step of a 0.05 s run."""
    from smvs_cli.bag.sim_log import simulate_to_bag

    cfg = replace_task(
        load_task("tracking"),
        duration_s=0.05,
        switching_gain=SwitchingGainConfig(kind="adaptive"),
    )
    path = tmp_path / "adaptive.mcap"
    res = simulate_to_bag(path, [cfg], flush_every_s=0.01)
    b = read_bag(path)
    assert _schemas(path)[0] == schema.FEATURE_TOPICS
    np.testing.assert_array_equal(b.gain, res.gain[0])
    np.testing.assert_array_equal(b.e, res.e[0])
    assert b.gain_kind == "adaptive" and b.summary["gain_kind"] == "adaptive"
    assert len(np.unique(b.gain)) > 1  # the gain moved (K(0) = u+ = 0.5 at the first step)
    cli = tmp_path / "cli.mcap"
    args = ["simulate", "tracking", "--duration", "0.05", "--gain", "adaptive"]
    res_cli = runner.invoke(app, [*args, "--log", str(cli)])
    assert res_cli.exit_code == 0, res_cli.output
    np.testing.assert_array_equal(read_bag(cli).gain, b.gain)  # deterministic


def test_simulate_log_of_an_ibvs_run_reads_back_its_8_features(tmp_path: Path) -> None:
    """``smvs simulate --features ibvs --log``: the simulator's e (8 wide) and pose error
    read back exactly; bag info and analyze take the bag."""
    from smvs_cli.bag.sim_log import simulate_to_bag

    cfg = replace_task(load_task("tracking"), duration_s=0.05, features="ibvs")
    path = tmp_path / "ibvs.mcap"
    res = simulate_to_bag(path, [cfg], flush_every_s=0.01)
    b = read_bag(path)
    assert b.e.shape == (51, 8) and b.pose_e.shape == (51, 6)
    np.testing.assert_array_equal(b.e, res.e[0])
    np.testing.assert_array_equal(b.phi, res.phi[0])
    np.testing.assert_array_equal(b.pose_e, res.pose_e[0])
    np.testing.assert_array_equal(b.gain, res.gain[0])
    cli = tmp_path / "cli.mcap"
    args = ["simulate", "tracking", "--duration", "0.05", "--features", "ibvs", "--log", str(cli)]
    assert runner.invoke(app, args).exit_code == 0
    info = json.loads(runner.invoke(app, ["bag", "info", str(cli), "--json"]).stdout)
    assert {t["topic"] for t in info["topics"]} == set(schema.FEATURE_TOPICS)
    assert info["run"]["summary"]["n_features"] == 8
    np.testing.assert_array_equal(read_bag(cli).e, b.e)
