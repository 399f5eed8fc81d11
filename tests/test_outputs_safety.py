"""Outputs never destroy data: existing files are refused unless --force, inputs are checked
before any output is opened, and a failed command leaves nothing under the final name (nor a
``.part``)."""

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from smvs_cli.cli.main import app

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def snapshot(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def one_line_error(res, *needles):
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1
    for n in needles:
        assert n in res.output, res.output


SHORT = ("simulate", "tracking", "--duration", "0.05")


def test_simulate_log_refuses_an_existing_bag_and_replaces_it_only_with_force(tmp_path):
    keep = tmp_path / "keep.mcap"
    keep.write_bytes(b"precious bytes")
    before = snapshot(tmp_path)
    one_line_error(run(*SHORT, "--log", keep), "keep.mcap", "exists", "--force")
    # an invalid run with --force is still refused before the file is touched
    one_line_error(run(*SHORT, "--ts", "inf", "--log", keep, "--force"), "--ts")
    assert snapshot(tmp_path) == before  # byte-identical, nothing added
    res = run(*SHORT, "--log", keep, "--force")
    assert res.exit_code == 0, res.output
    assert keep.read_bytes()[:8] == b"\x89MCAP0\r\n" and not (tmp_path / "keep.mcap.part").exists()


def test_simulate_log_checks_its_suffix_and_leaves_nothing_on_failure(tmp_path):
    one_line_error(run(*SHORT, "--log", tmp_path / "x.txt"), "x.txt", "expected a .mcap file")
    one_line_error(
        run(*SHORT, "--duration", "0.0005", "--log", tmp_path / "new.mcap"),
        "shorter than one sampling time",
    )
    one_line_error(run(*SHORT, "--gain", "inf"), "--gain", "finite")
    assert list(tmp_path.iterdir()) == []


def test_a_completed_log_has_no_part_left(tmp_path):
    bag = tmp_path / "run.mcap"
    res = run(*SHORT, "--log", bag, "--summary-json", tmp_path / "s.json")
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap", "s.json"]
    assert json.loads((tmp_path / "s.json").read_text())["e_norm_max"] >= 0.0


@pytest.mark.parametrize("dest", ["/proc/smvs-test/x.json", "/proc/version", "FOLDER"])
def test_summary_json_that_cannot_be_written_is_one_line(tmp_path, dest):
    if dest == "FOLDER":
        dest = str(tmp_path)
    one_line_error(run(*SHORT, "--summary-json", dest), dest)


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bag")
    bag = folder / "run.mcap"
    assert run(*SHORT, "--log", bag).exit_code == 0
    return bag


def test_recover_refuses_to_replace_a_bag_and_leaves_no_part(tmp_path, small_bag):
    cut = tmp_path / "cut.mcap"
    data = small_bag.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    other = tmp_path / "other_run.mcap"
    other.write_bytes(data)
    folder = tmp_path / "outdir"
    folder.mkdir()
    before = snapshot(tmp_path)
    one_line_error(run("bag", "recover", cut, "--out", other), "other_run.mcap", "--force")
    one_line_error(run("bag", "recover", cut, "--out", folder), "outdir", "folder")
    assert snapshot(tmp_path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap", "other_run.mcap", "outdir"]
    res = run("bag", "recover", cut, "--out", other, "--force")
    assert res.exit_code == 0, res.output
    assert other.read_bytes() != data and not (tmp_path / "other_run.mcap.part").exists()


def test_krc_files_keep_a_hand_edited_program(tmp_path):
    out = tmp_path / "krc"
    assert run("hil", "krc-files", "--out", out).exit_code == 0
    src = out / "smvs_rsi.src"
    src.write_bytes(src.read_bytes() + b"; edited at the cell\r\n")
    before = snapshot(out)
    one_line_error(run("hil", "krc-files", "--out", out), "smvs_rsi", "--force")
    assert snapshot(out) == before
    assert run("hil", "krc-files", "--out", out, "--force").exit_code == 0
    assert b"edited at the cell" not in src.read_bytes()
    assert sorted(p.name for p in out.iterdir()) == sorted(before)  # no .part left


@pytest.mark.parametrize(
    "args",
    [
        ("bench", "sim", "--duration", "0.002"),
        ("bench", "bag", "--messages", "20"),
        ("hil", "bench", "fuzz", "--count", "20"),
        ("hil", "bench", "latency", "--duration", "0.1"),
        ("hil", "emulate", "--server", "127.0.0.1:49999", "--duration", "0.1"),
        ("hil", "check", "--duration", "0.1"),
    ],
)
def test_bench_and_hil_summary_json_refuse_an_existing_file_before_any_work(tmp_path, args):
    keep = tmp_path / "keep.json"
    keep.write_bytes(b'{"precious": 1}\n')
    before = snapshot(tmp_path)
    one_line_error(run(*args, "--summary-json", keep), "--summary-json", "keep.json", "--force")
    one_line_error(run(*args, "--summary-json", tmp_path / "no" / "s.json"), "no such folder")
    one_line_error(run(*args, "--summary-json", tmp_path), "is a folder")
    assert snapshot(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == [
        "keep.json"
    ]


def test_bench_bag_summary_json_replaces_only_with_force(tmp_path):
    keep = tmp_path / "keep.json"
    keep.write_bytes(b'{"precious": 1}\n')
    res = run("bench", "bag", "--messages", "20", "--summary-json", keep, "--force")
    assert res.exit_code == 0, res.output
    assert json.loads(keep.read_text())["messages"] == 20
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.json"]  # no .part left


RENDER = ("vision", "render", "--target-pose", 0, 0, 0.5, 0, 0, 0)


def test_render_writes_through_a_part_file_and_leaves_none(tmp_path):
    out = tmp_path / "f.png"
    assert run(*RENDER, "--out", out).exit_code == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    first = out.read_bytes()
    one_line_error(run(*RENDER, "--out", out), "f.png", "--force")  # kept without --force
    bad = run(*RENDER, "--out", out, "--force", "--camera", tmp_path / "nosuch.yaml")
    one_line_error(bad, "nosuch")
    assert out.read_bytes() == first  # a failed render replaces nothing
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png"]  # no f.part.png left


@pytest.mark.parametrize("option", ["--out", "--summary-json"])
def test_calibrate_and_handeye_refuse_existing_outputs_without_force(tmp_path, option):
    """Their output check got --force's value in the option's place: every existing file
    was taken as replaceable (and then refused only by the missing views or pairs)."""
    keep = tmp_path / ("keep.yaml" if option == "--out" else "keep.json")
    keep.write_bytes(b"precious: 1\n")
    png = tmp_path / "a.png"
    assert run(*RENDER, "--out", png).exit_code == 0
    pairs = tmp_path / "pairs.yaml"
    pairs.write_text("pairs:\n- {q: [0, 0, 0, 0, 0, 0], cMo: [0, 0, 0.5, 0, 0, 0]}\n")
    outs = {"--out": keep} if option == "--out" else {"--out": tmp_path / "new.yaml", option: keep}
    flat = [str(a) for kv in outs.items() for a in kv]
    before = snapshot(tmp_path)
    one_line_error(run("vision", "calibrate", png, *flat, "--no-progress"), "keep.", "--force")
    one_line_error(run("vision", "handeye", pairs, *flat), "keep.", "--force")
    assert snapshot(tmp_path) == before


def test_a_failed_figure_save_leaves_nothing_under_its_name(tmp_path):
    """A figure whose save fails midway (disk full, killed) leaves neither a truncated PNG
    under the final name nor a .part beside it, and the figure is closed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from smvs_cli.analysis.figures import _save

    fig = plt.figure()
    target = tmp_path / "fig10.png"

    def broken_savefig(fname, **kw):
        Path(fname).write_bytes(b"\x89PNG half")
        raise OSError("No space left on device")

    fig.savefig = broken_savefig
    with pytest.raises(OSError, match="No space"):
        _save(fig, target)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    assert not plt.fignum_exists(fig.number)
    fig2 = plt.figure()
    assert _save(fig2, target) == target and target.read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig10.png"]
