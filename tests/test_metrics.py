"""The summary metrics (core.metrics), shared by the simulator and the bag analysis."""

import itertools
import math

import numpy as np
import pytest

from smvs_cli.analysis.metrics import diff_norm, path_deviation, reaching_index, run_metrics
from smvs_cli.bag.sim_log import scenario_config
from smvs_cli.config import ErrorsConfig, load_task, replace_task
from smvs_cli.core.metrics import METRIC_KEYS, ErrorExtrema, errors_label
from smvs_cli.sim import simulate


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


# ---------------------------------------------------------------- core.metrics, shared


def _oracle(e, phi, qd, band):
    """Plain-Python extrema of one run (lists of 6-vectors), without numpy."""
    rows = [[float(x) for x in r] for r in e]
    pa = [max(abs(float(x)) for x in r) for r in phi]
    reach = next((k for k, p in enumerate(pa) if p <= band), None)
    return {
        "e_norm_max": max(math.sqrt(sum(x * x for x in r)) for r in rows),
        "e_t_max": max(abs(x) for r in rows for x in r[:3]),
        "e_r_max": max(abs(x) for r in rows for x in r[3:]),
        "qd_abs_max": max(abs(float(x)) for r in qd for x in r),
        "reach": reach,
        "phi_sm_max": max(pa[reach:]) if reach is not None else None,
    }


@pytest.mark.parametrize("cuts", [[], [1], [37, 38, 200], [299]])
def test_error_extrema_over_blocks_equal_a_plain_loop(rng, cuts) -> None:
    """The simulator feeds blocks of steps, the analysis one block: same numbers, equal to a
    loop over the samples; the reaching sample may fall in any block."""
    n = 300
    e = rng.normal(size=(n, 6)) * 1e-3
    phi = np.abs(rng.normal(size=(n, 6))) * np.linspace(1.0, 1e-4, n)[:, None]
    qd = rng.normal(size=(n, 6))
    band = 2e-3 * 0.5
    acc = ErrorExtrema(np.array([band]))
    for a, b in itertools.pairwise([0, *cuts, n]):
        acc.update(e[None, a:b], phi[None, a:b], qd[None, a:b])
    want = _oracle(e, phi, qd, band)
    assert acc.samples == n
    assert acc.e_norm_max[0] == pytest.approx(want["e_norm_max"], rel=1e-15)  # m-rad norm
    assert acc.e_t_max[0] == want["e_t_max"] and acc.e_r_max[0] == want["e_r_max"]
    assert acc.qd_abs_max[0] == want["qd_abs_max"]
    assert want["reach"] is not None and acc.reach[0] == want["reach"]
    assert acc.phi_sm_max[0] == want["phi_sm_max"]
    assert reaching_index(phi, 1e-3, 0.5) == want["reach"]


def test_error_extrema_of_a_batch_and_the_speed_limit_ratio() -> None:
    e = np.zeros((2, 4, 6))
    phi = np.ones((2, 4, 6))
    phi[1, 2:] = 1e-6  # run 1 slides from sample 2 on; run 0 never
    qd = np.zeros((2, 4, 6))
    qd[0, 1, 5] = -3.0  # rad/s, against a limit of 6 rad/s
    qd[1, 3, 0] = 0.5  # rad/s, against a limit of 1 rad/s
    limit = np.array([[6.0] * 6, [1.0] * 6])
    acc = ErrorExtrema(np.array([1e-3, 1e-3]), limit)
    acc.update(e, phi, qd)
    assert list(acc.reach) == [-1, 2]
    assert acc.phi_sm_max[1] == 1e-6 and acc.phi_sm_max[0] == 0.0
    assert list(acc.qd_ratio_max) == [0.5, 0.5] and list(acc.qd_abs_max) == [3.0, 0.5]


def test_errors_label_lists_the_nonzero_errors() -> None:
    assert errors_label({"ce": 0.2, "te": 0.0, "qe": 0.175}) == "ce=0.2,qe=0.175"
    assert errors_label({"ce": 0.0}) is None


def test_analysis_of_the_logged_samples_equals_the_simulators_summary() -> None:
    """Every step recorded (0.4 s, smc-acc with ce): the bag analysis' metrics and the
    simulator's summary, from one implementation, agree to the last bit."""
    cfg = replace_task(load_task("tracking"), duration_s=0.4, errors=ErrorsConfig(ce=0.2))
    res = simulate([cfg])
    assert res.stride == 1
    config = scenario_config(res, 0)
    cam = res.camera_poses(0)[:, :3, 3]
    m = run_metrics(res.t_s, res.e[0], res.phi[0], res.qd_rad_s[0], cam, config)
    sim = res.metrics[0]
    same = [k for k in METRIC_KEYS if k not in ("steps", "wall_s", "steps_per_s")]
    assert {k: m[k] for k in same} == {k: sim[k] for k in same}
    assert sim["reaching_time_s"] == 0.0 and sim["errors"] == "ce=0.2"


@pytest.mark.parametrize("cuts", [[], [1], [37, 38, 200], [299]])
def test_command_ripple_and_sliding_gain_over_blocks_equal_a_plain_loop(rng, cuts) -> None:
    """RMS of ||u_k - u_{k-1}|| over the pairs from the reaching sample on, and the largest
    gain from it on, against a loop over the samples; the pose error gives e_t / e_r."""
    n = 300
    e = rng.normal(size=(n, 8)) * 1e-3  # 8 IBVS features
    pose = rng.normal(size=(n, 6)) * 1e-3
    phi = np.abs(rng.normal(size=(n, 8))) * np.geomspace(1.0, 1e-6, n)[:, None]
    u = rng.normal(size=(n, 6))
    gain = np.abs(rng.normal(size=(n, 8)))
    band = 2e-3 * 0.5
    acc = ErrorExtrema(np.array([band]))
    for a, b in itertools.pairwise([0, *cuts, n]):
        acc.update(e[None, a:b], phi[None, a:b], None, pose[None, a:b], gain[None, a:b],
                   u[None, a:b])  # fmt: skip
    reach = next(k for k in range(n) if max(abs(phi[k])) <= band)
    assert 0 < reach < n - 10 and acc.reach[0] == reach
    sq = [sum((u[k, i] - u[k - 1, i]) ** 2 for i in range(6)) for k in range(reach + 1, n)]
    assert acc.command_ripple(0) == pytest.approx(math.sqrt(sum(sq) / len(sq)), rel=1e-12)
    assert acc.gain_sm_max[0] == max(max(gain[k]) for k in range(reach, n))
    assert acc.e_t_max[0] == abs(pose[:, :3]).max() and acc.e_r_max[0] == abs(pose[:, 3:]).max()
    assert acc.e_norm_max[0] == pytest.approx(max(math.sqrt(sum(x * x for x in r)) for r in e))


def test_command_ripple_of_a_hand_made_run() -> None:
    """A command alternating +-1 on one joint from sample 2 (the reaching one) on: each
    change is 2 (in the command's unit); before reaching the changes do not count."""
    u = np.zeros((1, 6, 6))
    u[0, :2, 0] = [100.0, -50.0]  # reaching phase: large changes, not counted
    u[0, 2:, 0] = [1.0, -1.0, 1.0, -1.0]
    phi = np.ones((1, 6, 6))
    phi[0, 2:] = 1e-9
    acc = ErrorExtrema(np.array([1e-3]))
    acc.update(np.zeros((1, 6, 6)), phi, None, gain=np.full((1, 6, 6), 0.5), command=u)
    assert acc.command_ripple(0) == 2.0
    assert acc.gain_sm_max[0] == 0.5
    never = ErrorExtrema(np.array([np.nan]))  # a continuous law: no sliding phase
    never.update(np.zeros((1, 6, 6)), phi, None, command=u)
    assert never.command_ripple(0) is None
