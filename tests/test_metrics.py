"""Pure metrics of logged runs."""

import numpy as np
import pytest

from smvs_cli.analysis.metrics import diff_norm, path_deviation, reaching_index, run_metrics


def test_path_deviation_of_a_bent_path_is_the_bend_height() -> None:
    p = np.array([[0.0, 0, 0], [0.5, 0.002, 0], [1.0, 0, 0]])
    assert path_deviation(p) == pytest.approx(0.002, abs=1e-15)  # m
    line = np.linspace([0.0, 0, 0], [1.0, 2.0, 3.0], 50)
    assert path_deviation(line) == pytest.approx(0.0, abs=1e-12)  # m


def test_diff_norm_interpolates_onto_the_first_grid() -> None:
    t_a = np.linspace(0.0, 1.0, 11)
    t_b = np.linspace(0.0, 1.0, 101)
    a = np.zeros((11, 6))
    b = np.outer(t_b, np.ones(6))  # ||b(t)|| = sqrt(6) t
    t, d = diff_norm(t_a, a, t_b, b)
    np.testing.assert_allclose(t, t_a)
    np.testing.assert_allclose(d, np.sqrt(6.0) * t_a, atol=1e-12)


def test_reaching_index_uses_twice_ts_u_plus() -> None:
    phi = np.zeros((5, 6))
    phi[:3, 2] = [0.1, 0.01, 0.0011]
    assert reaching_index(phi, 1e-3, 0.5) == 3  # |phi| <= 2 Ts u+ = 1e-3 from sample 3
    assert reaching_index(np.ones((4, 6)), 1e-3, 0.5) is None


def test_run_metrics_names_and_values() -> None:
    t = np.linspace(0.0, 1.0, 101)
    e = np.zeros((101, 6))
    e[:, 0] = 0.01 * np.exp(-t)
    e[:, 4] = -0.002
    cfg = {
        "task": {"task": "positioning", "ts_s": 1e-3, "jacobian": "pinv", "errors": {}},
        "law": {"name": "smc-acc", "order": 2, "sliding": True},
        "u_plus": 1.0,
    }
    m = run_metrics(t, e, np.zeros((101, 6)), np.full((101, 6), 0.3), None, cfg)
    assert m["e_t_max_m"] == pytest.approx(0.01)
    assert m["e_r_max_rad"] == pytest.approx(0.002)
    assert m["e_norm_initial"] == pytest.approx(np.hypot(0.01, 0.002))
    assert m["reaching_time_s"] == 0.0
    assert m["chattering_band"] == pytest.approx(1e-3)
    assert m["qd_abs_max"] == pytest.approx(0.3)
    assert m["command_kind"] == "acceleration"
    assert m["path_deviation_max_m"] is None
