"""The RSI server's cycle function and its integrator, without sockets."""

from typing import Any

import numpy as np
import pytest
from rsi_helpers import DT, rsi_config

from smvs_cli.rsi.codec import build_rob, parse_sen
from smvs_cli.rsi.motion import CorrectionIntegrator
from smvs_cli.rsi.server import RsiServer

PEER = ("10.0.0.2", 49152)
Q0_DEG = [10.0, -90.0, 90.0, 0.0, 30.0, 0.0]


def rob(ipoc, q_deg=Q0_DEG, delay=0):
    return build_rob(ipoc, aipos_deg=q_deg, aspos_deg=q_deg, delay=delay)


def test_locks_onto_the_first_peer_and_records_the_start(robot):
    s = RsiServer(rsi_config(), robot, controller="10.0.0.2")
    assert s.latest_state().mode == "waiting"
    reply = s.process(rob(100), PEER, 0.0)
    assert reply is not None
    assert parse_sen(reply).ipoc == 100 and parse_sen(reply).ak_deg == (0.0,) * 6
    q_start = s.latest_state().q_start_rad
    assert q_start is not None
    np.testing.assert_allclose(q_start, np.deg2rad(Q0_DEG), atol=1e-9)
    assert s.process(rob(104), ("10.0.0.3", 49152), 0.0) is None  # another controller
    assert s.process(rob(104), ("10.0.0.2", 49153), 0.0) is None  # the locked one's port only
    assert s.process(rob(104, delay=3), PEER, 0.0) is not None
    assert s.counts["dropped"] == 2 and s.counts["cycles"] == 2 and s.delay_max == 3


def _served(server, ipocs):
    """Feed the datagrams of these IPOCs to ``server``; the AK (deg) of each reply, or None."""
    out = []
    for ipoc in ipocs:
        reply = server.process(rob(ipoc), PEER, 0.0)
        out.append(None if reply is None else parse_sen(reply).ak_deg)
    return out


def test_duplicate_and_old_ipoc_are_not_integrated_twice(robot):
    def server():
        s = RsiServer(rsi_config(), robot, controller="any")
        s.set_command("vel", [0.1] * 6, stamp=0.0)
        return s

    # the oracle: a server that sees each cycle once, in order
    clean = server()
    want = _served(clean, [100, 104, 108, 112])
    s = server()
    got = _served(s, [100, 104, 104, 100, 108, 10_000_000, 112])
    # the duplicate and the older one are not answered; a far-away IPOC (a corrupted or
    # forged stamp) is not answered and does not lock the real ones out
    assert got[2] is None and got[3] is None and got[5] is None
    # the cycles answered got the replies of the clean run: nothing was integrated twice
    assert [got[0], got[1], got[4], got[6]] == want
    assert want[1] != want[0] and want[2] != want[1]  # deg: it does move, the check bites
    assert s.latest_state().ak_rad == clean.latest_state().ak_rad
    assert s.counts["out_of_order"] == 2 and s.counts["ahead"] == 1
    assert s.counts["cycles"] == clean.counts["cycles"] == 4


def test_first_datagram_without_axes_is_refused(robot):
    s = RsiServer(rsi_config(), robot, controller="any")
    assert s.process(b"<Rob><IPOC>5</IPOC></Rob>", PEER, 0.0) is None
    assert s.counts["malformed"] == 1 and "start position" in str(s.last_error)
    assert s.process(rob(9), PEER, 0.0) is not None


def test_stale_command_latches_a_stop_until_cleared(robot):
    cfg = rsi_config()
    s = RsiServer(cfg, robot, controller="any")
    stale_s = cfg.server.stale_multiple * cfg.server.control_period_s  # 0.25 s
    s.set_command("vel", [0, 0, 0, 0, 0, 0.2], stamp=0.0)
    now, ipoc = 0.0, 0
    for _ in range(20):
        s.process(rob(ipoc), PEER, now)
        ipoc, now = ipoc + 4, now + DT
    assert s.latest_state().mode == "command"
    now = stale_s + 0.001
    for _ in range(200):
        s.process(rob(ipoc), PEER, now)
        ipoc, now = ipoc + 4, now + DT
    st = s.latest_state()
    assert st.mode == "stopped" and "stale" in str(st.stop_reason)
    assert st.qd_rad_s == (0.0,) * 6
    s.set_command("vel", [0, 0, 0, 0, 0, 0.2], stamp=now)  # fresh, but the stop is latched
    s.process(rob(ipoc), PEER, now)
    assert s.latest_state().mode == "stopped"
    s.clear_stop()
    s.set_command("vel", [0, 0, 0, 0, 0, 0.2], stamp=now)
    s.process(rob(ipoc + 4), PEER, now)
    assert s.latest_state().mode == "command" and s.latest_state().qd_rad_s[5] > 0


def test_request_stop_and_set_command_validation(robot):
    s = RsiServer(rsi_config(), robot, controller="any")
    with pytest.raises(ValueError, match="unknown command kind"):
        s.set_command("pos", [0] * 6)
    with pytest.raises(ValueError, match="6 finite"):
        s.set_command("acc", [0, 0, 0, 0, 0, float("nan")])
    s.set_command("acc", [1.0] * 6, stamp=0.0)
    s.process(rob(0), PEER, 0.0)
    s.request_stop("operator")
    s.process(rob(4), PEER, 0.0)
    assert s.latest_state().stop_reason == "operator"


def _integ(**kw: Any) -> CorrectionIntegrator:
    args: dict[str, Any] = {
        "dt_s": DT,
        "lo_rad": [-1.0] * 6,
        "hi_rad": [1.0] * 6,
        "v_max": [10.0] * 6,
        "a_max": [100.0] * 6,
        "j_max": [1000.0] * 6,
        "a_stop": [50.0] * 6,
        "max_step": [1.0] * 6,
    }
    args.update(kw)
    return CorrectionIntegrator(**args)


def test_jerk_is_integrated_three_times_exactly():
    integ = _integ()
    j = np.array([1.0, -2.0, 0.5, 0.0, 3.0, -1.0])  # rad/s^3
    n = 250
    for _ in range(n):
        integ.step("jerk", j.tolist())
    t = n * DT  # s
    np.testing.assert_allclose(integ.p, j * t**3 / 6, rtol=1e-9, atol=1e-15)  # rad
    np.testing.assert_allclose(integ.v, j * t**2 / 2, rtol=1e-9, atol=1e-15)  # rad/s
    np.testing.assert_allclose(integ.a, j * t, rtol=1e-9, atol=1e-15)  # rad/s^2


def test_velocity_command_is_integrated_once_with_bounded_acceleration():
    integ = _integ(a_max=[5.0] * 6)
    v = np.full(6, 0.1)  # rad/s
    for _ in range(500):
        integ.step("vel", v.tolist())
    np.testing.assert_allclose(integ.v, v, atol=1e-12)  # rad/s
    # ramp of 0.1 / 5 = 0.02 s at 5 rad/s^2 then constant: p = v (t - t_ramp / 2)
    np.testing.assert_allclose(integ.p, v * (500 * DT - 0.01), atol=1e-9)  # rad


def test_step_bound_and_limits_hold_for_a_wild_command(rng):
    integ = _integ(max_step=[0.01] * 6, lo_rad=[-0.05] * 6, hi_rad=[0.05] * 6)
    prev = np.array(integ.p)
    for k in range(2000):
        kind = ("acc", "jerk", "vel")[k % 3]
        p = np.array(integ.step(kind, rng.normal(0, 1e4, 6)))
        assert np.all(np.abs(p - prev) <= 0.01 + 1e-15)  # rad
        assert np.all(np.abs(p) <= 0.05 + 1e-15)  # rad
        assert np.all(np.abs(integ.v) <= 10.0 + 1e-12)  # rad/s
        prev = p


def test_safe_stop_from_full_speed_is_monotonic_and_bounded():
    integ = _integ(lo_rad=[-100.0] * 6, hi_rad=[100.0] * 6)
    for _ in range(100):
        integ.step("acc", [100.0] * 6)  # up to v_max
    assert integ.v[0] == pytest.approx(10.0)
    speeds = [abs(integ.v[0])]
    accs = [integ.a[0]]
    for _ in range(200):
        integ.stop_step()
        speeds.append(abs(integ.v[0]))
        accs.append(integ.a[0])
    assert integ.at_rest
    assert np.all(np.diff(speeds) <= 1e-12)  # rad/s: never speeds up
    assert np.max(np.abs(accs)) <= 50.0 + 1e-9  # rad/s^2: a_stop
    assert np.max(np.abs(np.diff(accs))) <= 1000.0 * DT + 1e-9  # rad/s^2 per cycle: j dt
