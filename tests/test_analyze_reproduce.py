"""``smvs reproduce --only``: a cheap subset end to end (simulate, log, figures, claims)."""

import json
from pathlib import Path

import numpy as np
import pytest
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

runner = CliRunner()


def test_select_figures_accepts_ids_and_numbers() -> None:
    assert select_figures(None) == [f"fig{i:02d}" for i in range(2, 13)]
    assert select_figures("7, fig08,fig07") == ["fig07", "fig08"]
    with pytest.raises(ValueError, match="unknown figure id 'fig13'"):
        select_figures("fig13")


def test_every_claim_names_figures_that_exist() -> None:
    assert list(CLAIMS) == [f"C{i}" for i in range(1, 8)]
    for _, _, figs in CLAIMS.values():
        assert set(figs) <= set(FIGURES)
    assert list(rt.CLAIMS) == ["C8", "C9"]
    for _, _, figs in rt.CLAIMS.values():
        assert set(figs) <= set(rt.FIGURES)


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
