"""``smvs reproduce --only``: a cheap subset end to end (simulate, log, figures, claims)."""

import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from typer.testing import CliRunner

from smvs_cli.analysis import realtime as rt
from smvs_cli.analysis.reproduce import (
    CLAIMS,
    FIGURES,
    Experiment,
    evaluate_claims,
    select_figures,
)
from smvs_cli.bag.reader import BagData
from smvs_cli.cli.main import app
from smvs_cli.config import data_dir, load_task
from smvs_cli.errors import InputError
from smvs_cli.experiments import load_paper, paper, thresholds_table
from smvs_cli.sim.bench import error_case_batch

runner = CliRunner()


def test_select_figures_accepts_ids_and_numbers() -> None:
    assert select_figures(None) == [f"fig{i:02d}" for i in range(2, 13)]
    assert select_figures("7, fig08,fig07") == ["fig07", "fig08"]
    with pytest.raises(ValueError, match="unknown figure id 'fig13'"):
        select_figures("fig13")


def test_every_claim_names_figures_that_exist() -> None:
    assert list(CLAIMS) == [f"C{i}" for i in range(1, 8)]
    for c in CLAIMS.values():
        assert set(c.figures) <= set(FIGURES)
    assert list(rt.CLAIMS) == ["C8", "C9"]
    for c in rt.CLAIMS.values():
        assert set(c.figures) <= set(rt.FIGURES)


@pytest.mark.slow
def test_reproduce_tracking_subset(tmp_path: Path) -> None:
    """Fig 7 and 8 (4 tracking runs, 10 s at 1 ms, one batch): figures, bags, C4 and C5."""
    out = tmp_path / "rep"
    res = runner.invoke(
        app, ["reproduce", "--out", str(out), "--only", "fig07,fig08", "--summary-json", "-"]
    )
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert sorted(p.name for p in out.glob("fig*.png")) == ["fig07.png", "fig08.png"]
    assert all((out / f).stat().st_size > 50_000 for f in ("fig07.png", "fig08.png"))
    bags = sorted((out / "bags").glob("*.mcap"))
    assert len(bags) == 4
    with AnyReader([bags[0]]) as r:
        assert {c.topic for c in r.connections} >= {"/servo/state", "/smvs/run"}
    claims = json.loads((out / "claims.json").read_text())
    assert claims == rep["claims"]
    assert [c["id"] for c in claims] == ["C4", "C5"]
    for c in claims:
        assert set(c) == {"id", "claim", "paper", "measured", "threshold", "pass"}
        assert c["pass"] is True
    c4 = claims[0]["measured"]
    assert max(c4.values()) < 7e-4  # m, rad: the paper's 0.7 mm
    md = (out / "claims.md").read_text()
    assert "| C4 |" in md and "| C5 |" in md
    # a second run into the same folder is refused before any work, naming the file
    again = runner.invoke(app, ["reproduce", "--out", str(out), "--only", "fig07"])
    assert again.exit_code == 2 and "exist already (use --force" in again.output
    assert (out / "claims.md").read_text() == md


def _fake_bag(summary: dict[str, float]) -> BagData:
    z = np.zeros((3, 6))
    return BagData(
        path=Path("fake.mcap"),
        run={"config": {}, "summary": summary},
        t_s=np.arange(3.0),
        q_rad=z,
        qd_rad_s=z,
        qdd_rad_s2=z,
        s=z,
        e=z,
        ed=z,
        edd=z,
        phi=z,
        command=z,
        command_integral=z,
        camera_p_m=np.zeros((0, 3)),
        camera_R=np.zeros((0, 3, 3)),
        target_p_m=np.zeros((0, 3)),
        target_R=np.zeros((0, 3, 3)),
        points_u_px=np.zeros((0, 0)),
        points_v_px=np.zeros((0, 0)),
    )


@pytest.mark.parametrize(("acc_m", "jerk_m", "ok"), [(2e-4, 1e-4, True), (2e-4, 8e-4, False)])
def test_claim_c4_pass_follows_the_numbers(acc_m: float, jerk_m: float, ok: bool) -> None:
    phi = {"phi_abs_max_sm": 1e-4}
    bags = {
        Experiment("tracking", "smc-acc").key: _fake_bag({"e_norm_max": acc_m, **phi}),
        Experiment("tracking", "smc-jerk").key: _fake_bag({"e_norm_max": jerk_m, **phi}),
    }
    for c in ("smc-acc", "smc-jerk"):
        bags[Experiment("tracking", c, "transpose").key] = _fake_bag(phi)
    (c4,) = [c for c in evaluate_claims(bags, ["fig07", "fig08"]) if c["id"] == "C4"]
    assert c4["pass"] is ok
    assert c4["measured"]["smc-jerk pinv e_norm_max"] == jerk_m


@pytest.mark.parametrize(("acc_m", "ok"), [(6.99e-4, True), (7e-4, False)])
def test_claim_c4_is_judged_by_the_threshold_of_the_claims_file(acc_m: float, ok: bool) -> None:
    """C4's bound is the file's 0.7 mm (strict): at 0.7 mm the claim fails."""
    assert paper().claims["C4"].thresholds["e_norm_max"] == 7e-4  # m-rad norm, the paper's
    phi = {"phi_abs_max_sm": 1e-4}
    bags = {
        Experiment("tracking", "smc-acc").key: _fake_bag({"e_norm_max": acc_m, **phi}),
        Experiment("tracking", "smc-jerk").key: _fake_bag({"e_norm_max": 1e-4, **phi}),
    }
    for c in ("smc-acc", "smc-jerk"):
        bags[Experiment("tracking", c, "transpose").key] = _fake_bag(phi)
    (c4, _) = evaluate_claims(bags, ["fig07", "fig08"])
    assert c4["pass"] is ok
    assert c4["threshold"] == "tracking, ideal case, J^+: max ||e|| < 0.7 mm (0.0007), every step"
    assert c4["claim"] == "tracking error always below 0.7 mm for SMC (ideal case)"


def test_the_claims_file_gives_the_cases_and_their_labels() -> None:
    p = paper()
    assert list(p.error_cases) == ["a", "b", "c", "d", "e", "f"]
    labels = [p.case_label(c) for c in p.error_cases]
    assert labels == [
        "(a) ideal",
        "(b) ce = 0.2",
        "(c) te = 0.4",
        "(d) mde = 0.05 m, mre = 0.35 rad",
        "(e) dhe = 0.2",
        "(f) qe = 0.175 rad",
    ]
    assert p.all_errors == {"ce": 0.2, "te": 0.2, "mde": 0.02, "mre": 0.2, "dhe": 0.1, "qe": 0.1}
    # the benchmark's Fig 10 batch runs those cases, in that order (3 laws each)
    batch = error_case_batch(load_task("tracking"))
    assert [b.errors.nonzero() for b in batch[::3]] == list(p.error_cases.values())


def test_docs_thresholds_table_is_the_one_rendered_from_the_claims_file() -> None:
    doc = (Path(__file__).parent.parent / "docs" / "reproduce.md").read_text()
    table = thresholds_table()
    assert table in doc
    assert "| C9 | smc-acc with je = 0.3, over the whole run: max \\|e_T,i\\| < 10 mm" in table


def _write_claims(tmp_path: Path, edit: Callable[[dict[str, Any]], None]) -> Path:
    data = yaml.safe_load((data_dir() / "reference" / "paper_claims.yaml").read_text())
    edit(data)
    p = tmp_path / "claims.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _set(*keys: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(d: dict[str, Any]) -> None:
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value

    return edit


def _drop(*keys: str) -> Callable[[dict[str, Any]], None]:
    def edit(d: dict[str, Any]) -> None:
        for k in keys[:-1]:
            d = d[k]
        del d[keys[-1]]

    return edit


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            _drop("claims", "C4", "thresholds", "e_norm_max"),
            "claims.C4.thresholds.e_norm_max: missing",
        ),
        (
            _set("claims", "C4", "thresholds", "e_norm_mx", value=1.0),
            "e_norm_mx: unknown threshold",
        ),
        (
            _set("claims", "C1", "thresholds", "path_deviation_max_m", value="1e-3"),
            "claims.C1.thresholds.path_deviation_max_m: expected a finite number, got '1e-3'",
        ),
        (
            _set("claims", "C1", "threshold", value="< {path_dev:mm}"),
            "claims.C1.threshold: placeholder {path_dev} names no threshold",
        ),
        (
            _set("claims", "C2", "figures", value=["5"]),
            "claims.C2.figures[0]: expected a figure id",
        ),
        (_drop("claims", "C9"), "claims.C9: missing required key"),
        (_set("claims", "C10", value={}), "claims.C10: unknown claim"),
        (
            _set("error_cases", "a", value={"ce": 0.1}),
            "error_cases: the first case must be the ideal",
        ),
        (
            _set("error_cases", "b", value={"ce": 20.0}),
            "error_cases.b ce: expected -1 < value < 10, got 20",
        ),
        (_set("error_cases", "c", value={"tee": 0.4}), "error_cases.c: unknown key 'tee'"),
        (_set("all_errors", "je", value=0.3), "all_errors.je: the simulated cases"),
        (_set("extra", value=1), "extra: unknown key"),
    ],
)
def test_a_broken_claims_file_is_refused_naming_file_and_key(
    tmp_path: Path, edit: Callable[[dict[str, Any]], None], message: str
) -> None:
    p = _write_claims(tmp_path, edit)
    with pytest.raises(InputError, match=re.escape(message)) as exc:
        load_paper(p)
    assert str(exc.value).startswith(str(p))
