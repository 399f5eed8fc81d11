"""``simulate --log`` streams the bag while it simulates: the finished bag holds the run's
samples exactly, a SIGKILLed run leaves a ``.part`` that recovers to all the simulated work it
reported, an exception leaves nothing; and the compile notice appears only when numba has no
cached kernel."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from smvs_cli.bag.reader import bag_info, read_bag, recover_bag
from smvs_cli.bag.sim_log import SimBagLog, simulate_to_bag, write_sim_bag
from smvs_cli.bag.writer import BagWriter
from smvs_cli.cli.main import app
from smvs_cli.cli.simulate import COMPILE_NOTICE
from smvs_cli.config import ErrorsConfig, load_task, replace_task
from smvs_cli.sim import simulate
from smvs_cli.sim import simulator as simulator_module
from smvs_cli.sim.scenario import camera_poses

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]
FIELDS = ("q_rad", "qd_rad_s", "qdd_rad_s2", "e", "ed", "edd", "phi", "command")


def _messages(path: Path) -> list[tuple[str, int, int, int, bytes]]:
    with open(path, "rb") as f:
        return [
            (ch.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
            for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def _ns(t_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t_s) * 1e9).astype(np.int64)


def _child_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def streamed(tmp_path_factory: pytest.TempPathFactory):
    """A 2.5 s smc-jerk tracking run with errors, streamed, and its SimResult."""
    cfg = replace_task(
        load_task("tracking"), duration_s=2.5, controller="smc-jerk", errors=ErrorsConfig(ce=0.2)
    )
    path = tmp_path_factory.mktemp("stream") / "run.mcap"
    result = simulate_to_bag(path, [cfg], 0, command_line="smvs test")
    return path, result


def test_streamed_bag_holds_the_runs_samples_exactly(streamed, tmp_path: Path) -> None:
    path, result = streamed
    assert not path.with_name(path.name + ".part").exists()
    # against the SimResult: every recorded sample, bit for bit
    b = read_bag(path)
    assert b.cut is None
    np.testing.assert_array_equal(_ns(b.t_s), _ns(result.t_s))  # stamps: the same ns
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(b, name), getattr(result, name)[0], err_msg=name)
    np.testing.assert_array_equal(b.s, result.e[0])  # s = e, s_ref = 0
    F_M_C = camera_poses(result.scenarios[0], result.q_rad[0])
    np.testing.assert_array_equal(b.camera_p_m, F_M_C[:, :3, 3])
    # against the bag written after the run: the same messages (topic, stamps, sequence
    # numbers, bytes) in the same order; the stream adds the start record (summary {})
    after = tmp_path / "after.mcap"
    write_sim_bag(after, result, 0, command_line="smvs test")
    ref, got = _messages(after), _messages(path)
    assert [m for m in got if m[0] != "/smvs/run"] == [m for m in ref if m[0] != "/smvs/run"]
    assert sum(m[0] == "/smvs/run" for m in ref) == 1
    assert sum(m[0] == "/smvs/run" for m in got) == 2
    assert all(m[1] == 0 for m in got if m[0] == "/smvs/run")  # stamped at t = 0, as before
    # the run record the readers take is the one with the summary, as the old bag's
    ref_run, got_run = read_bag(after).run, b.run
    assert got_run["summary"] == result.metrics[0] and got_run["summary"] == ref_run["summary"]
    no_clock = lambda c: {k: v for k, v in c.items() if k != "wall_start_ns"}  # noqa: E731
    assert no_clock(got_run["config"]) == no_clock(ref_run["config"])
    assert got_run["label"] == ref_run["label"] and got_run["command_line"] == "smvs test"


def test_stream_finishes_a_chunk_at_every_simulated_second(streamed) -> None:
    """The file is flushed after each second of simulated time (0 .. 0.999 s, 1 .. 1.999 s),
    so that a kill loses at most about one second of the run."""
    path, _ = streamed
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    ends_ms = {ci.message_end_time // 1_000_000 for ci in summary.chunk_indexes}
    assert {999, 1999} <= ends_ms


def test_a_sink_changes_no_number() -> None:
    """With a sink, the blocks are at most 1 s of simulated time (100 steps at Ts = 10 ms
    instead of 1000): the records and the metrics are bit-identical to a run without one,
    and the sink sees every record once, in order."""
    cfg = replace_task(load_task("positioning"), duration_s=3.0, ts_s=0.01)
    cfgs = [cfg, replace_task(cfg, controller="cont-acc", errors=ErrorsConfig(te=0.2))]

    class Collect:
        def start(self, header):
            self.header = header
            self.blocks = []

        def block(self, block):
            self.blocks.append((block.first, block.t_s.copy(), block.q_rad.copy()))

    sink = Collect()
    plain = simulate(cfgs, max_records=151)
    fed = simulate(cfgs, max_records=151, sink=sink)
    assert plain.stride == fed.stride == 2
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(fed, name), getattr(plain, name), err_msg=name)
    drop = lambda m: {k: v for k, v in m.items() if k not in ("wall_s", "steps_per_s")}  # noqa: E731
    assert [drop(m) for m in fed.metrics] == [drop(m) for m in plain.metrics]
    assert sink.header.records == 151 and sink.header.steps == 300
    firsts = [f for f, _, _ in sink.blocks]
    assert firsts == list(range(0, 151, 50))  # 100 steps = 50 records per block
    np.testing.assert_array_equal(np.concatenate([t for _, t, _ in sink.blocks]), plain.t_s)
    np.testing.assert_array_equal(np.concatenate([q for _, _, q in sink.blocks], 1), plain.q_rad)


def test_an_exception_during_the_run_leaves_no_file(tmp_path: Path) -> None:
    cfg = replace_task(load_task("tracking"), duration_s=3.0)
    path = tmp_path / "broken.mcap"

    def progress(done: int, total: int) -> None:
        if done >= 2000:
            raise RuntimeError("interrupted at 2 s")

    with pytest.raises(RuntimeError, match="interrupted"):
        simulate_to_bag(path, [cfg], 0, progress=progress)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_sim_bag_log_refuses_a_nonpositive_flush_interval(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "x.mcap") as w, pytest.raises(ValueError, match="flush interval"):
        SimBagLog(w, 0, flush_every_s=0.0)


PAUSING_CHILD = textwrap.dedent(
    """
    import sys, time
    from smvs_cli.bag.sim_log import simulate_to_bag
    from smvs_cli.config import load_task, replace_task

    def progress(done, total):
        print(done, flush=True)
        if done >= 3000:  # 3 s simulated: wait to be killed
            print("paused", flush=True)
            time.sleep(600)

    cfg = replace_task(load_task("tracking"), controller="smc-jerk")
    simulate_to_bag(sys.argv[1], [cfg], 0, progress=progress)
    """
)


def test_sigkill_mid_run_recovers_every_reported_sample(tmp_path: Path) -> None:
    """Killed after reporting 3 s of a 10 s run: the .part holds exactly those 3000 samples
    of every topic (a block's samples are in the file before its progress is reported), equal
    to an uninterrupted run's, and the recovered bag analyzes."""
    bag = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", PAUSING_CHILD, str(bag)],
        stdout=subprocess.PIPE,
        text=True,
        env=_child_env(),
    )
    try:
        assert proc.stdout is not None
        lines = []
        while (line := proc.stdout.readline().strip()) not in ("paused", ""):
            lines.append(line)
        assert line == "paused", lines
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert int(lines[-1]) == 3000
    part = tmp_path / "killed.mcap.part"
    assert part.exists() and not bag.exists()
    rep = recover_bag(part)
    assert rep["output"] == str(tmp_path / "killed.recovered.mcap")
    assert rep["topics"]["/smvs/run"] == 1  # the start record: configuration, no summary
    assert {n for t, n in rep["topics"].items() if t != "/smvs/run"} == {3000}
    b = read_bag(rep["output"])
    assert b.summary == {} and b.config["task"]["controller"] == "smc-jerk" and b.cut is None
    full = simulate([replace_task(load_task("tracking"), controller="smc-jerk")])
    np.testing.assert_array_equal(_ns(b.t_s), _ns(full.t_s[:3000]))
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(b, name), getattr(full, name)[0, :3000])
    res = runner.invoke(app, ["analyze", rep["output"], "--out", str(tmp_path / "fig")])
    assert res.exit_code == 0, res.output


def test_sigkill_of_smvs_simulate_log_leaves_a_recoverable_part(tmp_path: Path) -> None:
    """The command itself, killed while it writes a 60 s run: the .part recovers to a
    gap-free prefix of whole samples that analyze reads."""
    bag = tmp_path / "cli.mcap"
    part = tmp_path / "cli.mcap.part"
    cmd = [sys.executable, "-c", "from smvs_cli.cli.main import main; main()", "simulate"]
    cmd += ["tracking"]
    cmd += ["--duration", "60", "--log", str(bag), "--summary-json", "-"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, env=_child_env())
    try:
        deadline = time.monotonic() + 300  # s: a hang fails, it does not block the suite
        while not (part.exists() and part.stat().st_size > 2_000_000):
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "the .part did not grow"
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL and not bag.exists()
    res = runner.invoke(app, ["bag", "recover", str(part)])  # as the .part's notice says
    assert res.exit_code == 0, res.output
    assert part.exists()  # recover never changes its input
    out = tmp_path / "cli.recovered.mcap"
    counts = {t["count"] for t in bag_info(out)["topics"] if t["topic"] != "/smvs/run"}
    b = read_bag(out)
    n = b.t_s.size
    interval = b.config["record_interval_s"]  # 4 ms: 60 s are decimated to 20000 samples
    assert n * interval >= 1.0 and max(counts) - n <= 1  # a flushed second, whole samples
    np.testing.assert_allclose(np.diff(b.t_s), interval, atol=1e-12)  # s: no gap
    res = runner.invoke(app, ["analyze", str(out), "--out", str(tmp_path / "fig")])
    assert res.exit_code == 0, res.output


# ---------------------------------------------------------------------- the compile notice


def _needs_compile_in_child(**env: str) -> bool:
    code = "from smvs_cli.sim.simulator import kernel_needs_compile as f; print(f())"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=_child_env(**env),
        check=True,
        timeout=120,
    )
    return {"True": True, "False": False}[out.stdout.strip()]


def test_kernel_needs_compile_without_a_cache_only(tmp_path: Path) -> None:
    simulate([replace_task(load_task("tracking"), duration_s=0.01)])  # cache written or loaded
    assert not simulator_module.kernel_needs_compile()  # loaded in this process
    assert not _needs_compile_in_child()  # a new process finds the cache
    assert _needs_compile_in_child(NUMBA_CACHE_DIR=str(tmp_path))  # an empty cache


@pytest.mark.parametrize("summary_to_stdout", [False, True])
def test_simulate_prints_the_compile_notice_when_it_compiles(monkeypatch, summary_to_stdout):
    monkeypatch.setattr(simulator_module, "kernel_needs_compile", lambda: True)
    args = ["simulate", "tracking", "--duration", "0.01"]
    res = runner.invoke(app, args + (["--summary-json", "-"] if summary_to_stdout else []))
    assert res.exit_code == 0, res.output
    if summary_to_stdout:  # the JSON alone on stdout, and no notice
        assert json.loads(res.stdout)["steps"] == 10
        assert COMPILE_NOTICE not in res.stderr
    else:
        assert COMPILE_NOTICE in res.stderr and COMPILE_NOTICE not in res.stdout


def test_simulate_says_nothing_of_compiling_when_cached():
    simulate([replace_task(load_task("tracking"), duration_s=0.01)])
    res = runner.invoke(app, ["simulate", "tracking", "--duration", "0.01"])
    assert res.exit_code == 0, res.output
    assert COMPILE_NOTICE not in res.stderr and COMPILE_NOTICE not in res.stdout
