"""`smvs simulate --realtime-model`: the runner's loop on simulated time, from the CLI."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from smvs_cli.cli.main import app


def test_realtime_model_runs_the_runner_loop_and_reports_its_summary():
    argv = ["simulate", "tracking", "--realtime-model", "--controller", "cont-vel"]
    argv += ["--duration", "2", "--error", "je=0.3", "--summary-json", "-"]
    res = CliRunner().invoke(app, argv)
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    assert s["backend"] == "model" and s["controller"] == "cont-vel" and s["je"] == 0.3
    assert s["stop_kind"] == "completed"
    # 2 s of the 0.1 s vision/control period: 20 steps, every frame seen
    assert s["control_steps"] == 20 and s["vision_lost"] == 0
    assert s["e_t_max_m"] < 0.010  # m: the tracking error stays inside C9's SMC bound


def test_realtime_model_refuses_the_fixed_step_options_by_name():
    for extra in (["--ts", "0.001"], ["--jacobian", "dls"], ["--log", "x.mcap"]):
        res = CliRunner().invoke(app, ["simulate", "tracking", "--realtime-model", *extra])
        assert res.exit_code == 2
        assert f"{extra[0]}: not with --realtime-model" in res.output
    res = CliRunner().invoke(app, ["simulate", "tracking", "--realtime-model", "--error", "ce=0.2"])
    assert res.exit_code == 2
    assert "the real-time model takes only je" in res.output
