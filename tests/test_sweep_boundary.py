"""Where sliding is lost in a sweep's maps: the band's growth over the same law's and map's
error-free band (smvs_cli/sweep/figures.py), so that J^T, whose band is several Ts u+ with
no error, is not called lost at zero error."""

from __future__ import annotations

from smvs_cli.sweep.figures import band_growth, boundary


def _row(jac: str, x: float, ratio: float) -> dict:
    return {"controller": "smc-acc", "jacobian": jac, "ce": x, "phi_band_ratio": ratio}


def test_transpose_is_judged_against_its_own_error_free_band() -> None:
    rows = [
        _row("transpose", 0.0, 5.0),  # J^T: 5 Ts u+ without any error (C5)
        _row("transpose", 0.1, 7.0),  # 1.4x its error-free band: kept
        _row("transpose", 0.2, 8.0),  # 1.6x: lost
        _row("pinv", 0.0, 0.9),  # J^+ below Ts u+: the reference is Ts u+ itself
        _row("pinv", 0.1, 1.4),
        _row("pinv", 0.2, 1.6),
    ]
    assert boundary(rows, "ce") == {("smc-acc", "transpose"): 0.2, ("smc-acc", "pinv"): 0.2}
    growth, all_zero = band_growth(rows, "ce")
    assert all_zero
    assert growth[("smc-acc", "transpose")] == [(0.0, 1.0), (0.1, 1.4), (0.2, 1.6)]
    assert growth[("smc-acc", "pinv")] == [(0.0, 0.9), (0.1, 1.4), (0.2, 1.6)]


def test_an_axis_without_zero_is_judged_against_ts_u_plus() -> None:
    rows = [_row("transpose", 0.1, 5.0), _row("transpose", 0.2, 8.0)]
    growth, all_zero = band_growth(rows, "ce")
    assert not all_zero
    assert growth[("smc-acc", "transpose")] == [(0.1, 5.0), (0.2, 8.0)]
    assert boundary(rows, "ce") == {("smc-acc", "transpose"): 0.1}
