"""The real-time runner against the KR C4 emulator (its own process) over 127.0.0.1."""

import dataclasses

import numpy as np
import pytest
from rsi_helpers import skip_if_machine_stalled
from typer.testing import CliRunner

from smvs_cli.cli.main import app
from smvs_cli.config import load_robot, load_target
from smvs_cli.config.rsi import load_rsi
from smvs_cli.core.robot import RobotModel
from smvs_cli.runtime.runner import load_realtime, run_realtime
from smvs_cli.runtime.stops import ExitCode


@pytest.mark.slow
def test_positioning_in_real_time_converges_and_logs(tmp_path):
    bag = tmp_path / "run.mcap"
    s = run_realtime(load_realtime("positioning"), "sim", duration_s=3.0, log=bag)
    assert s.stop_kind == "completed" and s.exit_code == 0
    assert s.loop.vision_lost == 0 and s.loop.control_steps >= 25  # Ts = 0.1 s
    # e decays as exp(-t / Ka), Ka = 10 s: after about 3 s to about 0.74 of its start
    ratio = s.errors.e_norm_final / s.errors.e_norm_initial
    assert 0.6 < ratio < 0.9
    assert s.errors.e_t_max_m == pytest.approx(0.111, abs=0.005)  # m: |s_x(0)| of Sec 11.1 viii
    emu = s.rsi.emulator
    assert emu.stop_reason.startswith("Stop requested by the sensor")  # our end of run
    # the joints were at rest before RSI was stopped, and the Stop was ours
    assert s.server_mode == "stopped" and s.rsi.server.stop_sent
    robot = RobotModel.from_config(load_robot())
    v_lim = np.rad2deg(robot.qd_max_rad_s * load_rsi("default").server.vel_scale)
    assert emu.max_vel_deg_s <= v_lim.max() * 1.001  # deg/s: the server's velocity bound

    from rosbags.highlevel import AnyReader

    counts: dict[str, int] = {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    assert counts["/smvs/run"] == 2  # at the start (summary {}) and at the end
    assert counts["/servo/state"] == counts["/camera/pose"] == counts["/joint_states"] >= 25


@pytest.mark.slow
def test_a_lost_target_brings_the_robot_to_a_safe_stop():
    # the printed s(0) shifted so far that the screen is out of view at the start
    cfg = dataclasses.replace(load_realtime("positioning"), s0=(0.4, 0.0, 0.0, 0.0, 0.0, 0.0))
    s = run_realtime(cfg, "sim", duration_s=3.0)
    # the tracker's reason: not one of the target's dots in the image
    n_dots = len(load_target(cfg.target).points_m)
    assert s.stop_reason == f"target lost: found 0 dots, expected {n_dots}"
    assert s.stop_kind == "target_lost" and s.exit_code == ExitCode.TARGET_LOST
    # frames: every one processed was lost, at least the tolerated ones and the one that
    # stopped; no command from a frame
    assert s.loop.vision_lost == s.frames.vision_frames_processed >= cfg.lost_frames_max + 1
    assert s.frames.frames_used == 0 and s.errors is None
    assert s.rsi.emulator.max_vel_deg_s == 0.0  # deg/s: never seen, so nothing moved
    # the safe stop was ours (the sensor's Stop), not the controller's RSI timeout
    assert s.rsi.emulator.stop_reason.startswith("Stop requested by the sensor")


def test_run_bad_config_key_exits_2(tmp_path):
    from smvs_cli.config import config_dir

    text = (config_dir() / "realtime" / "positioning.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("u_plus:", "u_pluss:"))
    res = CliRunner().invoke(app, ["run", "positioning", "--config", str(bad)])
    assert res.exit_code == 2 and "u_pluss" in res.output


@pytest.mark.parametrize("key", ["ka: 10.0", "period_s: 0.1"])
def test_run_rejects_non_positive_values(tmp_path, key):
    from smvs_cli.config import ConfigError, config_dir

    text = (config_dir() / "realtime" / "positioning.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace(key, key.split(":")[0] + ": -1.0"))
    with pytest.raises(ConfigError, match=key.split(":")[0]):
        load_realtime(bad)


@pytest.mark.parametrize(
    ("value", "words"), [("-1", "0 <= value <= 10"), ("11", "0 <= value <= 10"), ("1.5", "")]
)
def test_run_rejects_a_bad_lost_frame_count(tmp_path, value, words):
    from smvs_cli.config import ConfigError, config_dir

    text = (config_dir() / "realtime" / "tracking.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("lost_frames_max: 2", f"lost_frames_max: {value}"))
    with pytest.raises(ConfigError, match=f"lost_frames_max.*{words}"):
        load_realtime(bad)


@pytest.mark.slow
def test_tolerated_lost_frames_do_not_stop_the_run_and_the_bag_stays_whole(tmp_path, monkeypatch):
    from smvs_cli.vision.tracking import FrameResult, TargetTracker

    real = TargetTracker.process
    k = load_realtime("positioning").lost_frames_max

    def losing(self, frame, pose_guess=None):
        n = self.__dict__.setdefault("_calls", 0)
        self._calls = n + 1
        if 10 <= n < 10 + k:  # k frames in a row, 1 s into the run
            return FrameResult("lost", None, None, float("inf"), "injected", False)
        return real(self, frame, pose_guess)

    monkeypatch.setattr(TargetTracker, "process", losing)
    bag = tmp_path / "run.mcap"
    s = run_realtime(load_realtime("positioning"), "sim", duration_s=3.0, log=bag)
    skip_if_machine_stalled(s)
    assert s.stop_kind == "completed", s.stop_reason
    assert s.loop.vision_lost == k and s.commands_held >= k
    from rosbags.highlevel import AnyReader

    counts: dict[str, int] = {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    # one record set per command from a good frame: none for the k steps on lost frames
    assert counts["/servo/state"] == counts["/camera/pose"] == counts["/joint_states"]
    assert counts["/servo/state"] <= s.loop.control_steps - k
