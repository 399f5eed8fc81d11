"""The KR C4 emulator's strictness (conventions §8), against a scripted responder on 127.0.0.1."""

import json
import re
import threading
import time
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from rsi_helpers import (
    rsi_config,
    rsi_threads_alive,
    run_loopback,
    skip_if_emulator_stalled,
    udp_socket,
)
from typer.testing import CliRunner

from smvs_cli.cli.main import app
from smvs_cli.config import ConfigError
from smvs_cli.rsi.codec import RsiProtocolError, build_sen, parse_rob
from smvs_cli.rsi.config import load_rsi
from smvs_cli.rsi.emulator import Emulator, Faults, kuka_abc_deg, rist_mm_deg
from smvs_cli.rsi.server import RsiServer


class Responder:
    """Answers ``<Rob>`` by a script: ``reply(n, ipoc) -> bytes | None`` (n = datagram count)."""

    def __init__(self, reply, delay_s=0.0):
        self.sock = udp_socket()
        self.sock.settimeout(0.05)
        self.reply = reply
        self.delay_s = delay_s
        self.n = 0
        self.rob = []
        self.raw = []
        self._exit = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._exit.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
            except TimeoutError:
                continue
            except OSError:
                break
            try:
                frame = parse_rob(data)
            except RsiProtocolError:
                continue
            self.rob.append(frame)
            self.raw.append(data)
            out = self.reply(self.n, frame.ipoc)
            self.n += 1
            if out is not None:
                if self.delay_s:
                    time.sleep(self.delay_s)
                self.sock.sendto(out, addr)

    def close(self):
        self._exit.set()
        self._t.join(2.0)
        self.sock.close()


def run_against(cfg, robot, reply, duration_s=2.0, delay_s=0.0, faults=None):
    resp = Responder(reply, delay_s)
    emu = Emulator(cfg, robot, resp.sock.getsockname(), duration_s, faults=faults, record=True)
    try:
        emu.start()
        res = emu.join(timeout=duration_s + 10.0)
    finally:
        emu.stop()
        resp.close()
    assert rsi_threads_alive() == []
    return emu, res, resp


def ramp(n_answered, sentype="ImFree", step_deg=0.01):
    """Replies with AK.A6 growing by ``step_deg`` per cycle for ``n_answered`` cycles, then
    silence."""

    def reply(n, ipoc):
        if n >= n_answered:
            return None
        return build_sen(sentype, ipoc, [0, 0, 0, 0, 0, step_deg * (n + 1)])

    return reply


def test_timeout_stop_after_consecutive_losses_with_holdon_1(robot):
    cfg = rsi_config(protocol={"timeout_cycles": 30, "holdon": 1})
    emu, res, resp = run_against(cfg, robot, ramp(50))
    assert res["stopped"] and res["stop_reason"].startswith("timeout")
    # 30 in a row stopped it, after the responder fell silent (it answers 50 cycles; a busy
    # machine may make some of those late, which are losses, never replies)
    assert res["max_consecutive_lost"] == 30 and 0 < res["replies"] <= 50
    assert res["cycles"] == res["replies"] + res["lost"]
    ak6 = np.array(emu.trace_ak_deg)[:, 5]
    # HOLDON=1: the last correction is held through the 30 losses, no jump
    held = ak6[-31]
    assert held >= 0.40  # deg: the ramp got through (0.50 if no reply was late)
    np.testing.assert_allclose(ak6[-30:], held, atol=1e-12)  # deg
    assert res["max_step_deg"] <= 0.05  # deg: ramp steps of 0.01 (a few if replies were late)
    # Delay counts the consecutive losses, as the controller reports it
    delays = [f.delay for f in resp.rob]
    assert delays[-29:] == list(range(1, 30))
    # the set point is the start plus the held correction
    assert res["q_setpoint_final_deg"][5] - res["q0_deg"][5] == pytest.approx(held, abs=1e-9)


def test_holdon_0_resets_the_correction_on_a_loss(robot):
    cfg = rsi_config(protocol={"timeout_cycles": 10, "holdon": 0})
    emu, res, _ = run_against(cfg, robot, ramp(40, step_deg=0.02))
    assert res["stopped"] and res["max_consecutive_lost"] == 10
    ak6 = np.array(emu.trace_ak_deg)[:, 5]
    assert ak6[-11] >= 0.6  # deg: the last accepted correction (0.80 if none was late)
    np.testing.assert_allclose(ak6[-10:], 0.0, atol=1e-12)  # deg: reset to zero
    assert res["max_step_deg"] == pytest.approx(ak6[-11], abs=1e-9)  # deg: the jump HOLDON=0 makes


def test_late_and_wrong_type_replies_count_as_lost(robot):
    cfg = rsi_config(protocol={"timeout_cycles": 15})
    _, res, _ = run_against(cfg, robot, ramp(1000), delay_s=0.0065)  # later than one cycle
    assert res["stopped"] and res["replies"] == 0 and res["lost"] == 15
    assert res["late"] >= 1  # they do arrive, but after the next cycle began
    _, res, _ = run_against(cfg, robot, ramp(1000, sentype="Other"))
    assert res["stopped"] and res["replies"] == 0 and res["lost"] == 15
    assert res["wrong_type"] >= 10  # (the others, late on a busy machine, count as late)


def test_malformed_replies_count_as_lost(robot):
    cfg = rsi_config(protocol={"timeout_cycles": 12})
    _, res, _ = run_against(cfg, robot, lambda n, ipoc: b"<Sen Type='ImFree'><AK A1='0'/></Sen>")
    assert res["stopped"] and res["replies"] == 0 and res["lost"] == 12
    assert res["malformed"] >= 8  # (the others, late on a busy machine, count as late)


def test_axiscorrmon_stops_rsi(robot):
    cfg = rsi_config()
    big = cfg.krc.axiscorrmon_max_deg[2] + 1.0

    def reply(n, ipoc):
        return build_sen("ImFree", ipoc, [0, 0, big if n >= 5 else 0, 0, 0, 0])

    _, res, _ = run_against(cfg, robot, reply)
    assert res["stopped"] and "AXISCORRMON" in res["stop_reason"] and "A3" in res["stop_reason"]
    # it stopped at the first big correction it accepted: after at most the 5 small replies
    # (fewer if some came late on a busy machine, which count as lost, not as replies)
    assert 1 <= res["replies"] <= 6 and res["cycles"] == res["replies"] + res["lost"]
    assert res["ak_final_deg"] == [0.0] * 6  # the offending correction was never applied


def test_axiscorr_clamps_and_stop_flag_stops(robot):
    cfg = rsi_config()
    up = cfg.krc.axiscorr_upper_deg[0]
    mon = cfg.krc.axiscorrmon_max_deg[0]
    assert up < mon

    def reply(n, ipoc):
        return build_sen("ImFree", ipoc, [mon - 0.1, 0, 0, 0, 0, 0], stop=n >= 20)

    emu, res, _ = run_against(cfg, robot, reply)
    assert res["stopped"] and "Stop" in res["stop_reason"]
    assert 1 <= res["replies"] <= 21 and res["cycles"] == res["replies"] + res["lost"]
    assert np.array(emu.trace_ak_deg)[:, 0].max() == pytest.approx(up, abs=1e-12)  # deg


def test_fault_injection_counts(robot):
    cfg = rsi_config()
    faults = Faults(drop=0.1, duplicate=0.1, corrupt=0.1)
    _, res, resp = run_against(cfg, robot, ramp(10_000, step_deg=0.0), 1.0, faults=faults)
    assert res["cycles"] == 250 and not res["stopped"]
    assert 5 < res["dropped_tx"] < 50 and 5 < res["duplicated_tx"] < 50
    assert 5 < res["corrupted_tx"] < 50
    # the responder parsed exactly the uncorrupted datagrams sent
    assert res["sent"] == res["cycles"] - res["dropped_tx"] + res["duplicated_tx"]
    assert res["duplicate_replies"] > 0  # a second copy answered: counted, not applied twice
    assert res["lost"] >= res["dropped_tx"] + res["corrupted_tx"]  # never answered
    assert len(resp.rob) <= res["sent"] - res["corrupted_tx"] + res["duplicated_tx"]


def test_rist_is_fk_with_kuka_zyx_angles(robot):
    from smvs_cli.core.robot import fk

    q = np.array([0.3, -1.2, 1.9, 0.4, -0.8, 2.0])  # rad
    x, y, z, a, b, c = rist_mm_deg(robot, q)
    T = fk(robot, q)
    np.testing.assert_allclose([x, y, z], T[:3, 3] * 1e3, atol=1e-9)  # mm
    A, B, C = np.deg2rad([a, b, c])

    def rz(t):
        return np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])

    def ry(t):
        return np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])

    def rx(t):
        return np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])

    np.testing.assert_allclose(rz(A) @ ry(B) @ rx(C), T[:3, :3], atol=1e-12)
    np.testing.assert_allclose(kuka_abc_deg(np.eye(3)), 0.0, atol=1e-12)  # deg


def test_fault_probabilities_are_checked():
    with pytest.raises(ValueError, match="drop"):
        Faults(drop=1.5)
    with pytest.raises(ValueError, match="delay_ms"):
        Faults(delay=0.1, delay_ms=-1.0)


# ----------------------------------------------------------------- the SEND list on the wire

KROSHU_SEND = ["RIst", "AIPos", "EIPos", "Delay"]  # kroshu's rsi_ethernet.xml SEND list


def read_by_position(data):
    """An independent reader of a fixed layout, as kroshu's SDK reads <Rob>: the children by
    position, each as (tag, values in the order written); no XML parser, no names looked up."""
    head, tail = b'<Rob Type="KUKA">', b"</Rob>"
    assert data.startswith(head) and data.endswith(tail), data
    body = data[len(head) : -len(tail)]
    element = re.compile(rb'<(\w+)((?: \w+="[^"]*")*)/>|<IPOC>(\d+)</IPOC>')
    out, pos = [], 0
    while pos < len(body):
        m = element.match(body, pos)
        assert m is not None, body[pos:]
        if m[1] is not None:
            out.append((m[1].decode(), [float(v) for v in re.findall(rb'="([^"]*)"', m[2])]))
        else:
            out.append(("IPOC", [float(m[3])]))
        pos = m.end()
    return out


def _still(n, ipoc):
    return build_sen("ImFree", ipoc, [0.0] * 6)  # zero correction: AIPos stays q0


@pytest.mark.parametrize(
    "send",
    [
        ("RIst", "RSol", "AIPos", "ASPos", "Delay"),
        tuple(KROSHU_SEND),
        ("Delay", "ESPos", "EIPos", "ASPos", "AIPos", "RSol", "RIst"),
        ("AIPos",),
    ],
)
def test_emulator_sends_exactly_the_send_list_in_its_order(robot, send):
    ext = (1.5, -2.0, 0.0, 0.0, 300.25, 0.0)  # controller units (deg or mm)
    cfg = rsi_config(protocol={"send": send}, emulator={"external_axes": ext})
    _, res, resp = run_against(cfg, robot, _still, duration_s=0.2)
    assert res["cycles"] == 50 and len(resp.raw) >= 45  # all sent; a few may be late
    for data in resp.raw:
        assert [el.tag for el in ET.fromstring(data)] == [*send, "IPOC"]
    for frame in resp.rob:
        if "EIPos" in send:
            assert list(frame.eipos.values()) == list(ext)
        if "ESPos" in send:
            assert list(frame.espos.values()) == list(ext)


def test_kroshu_layout_read_by_position_gives_aipos_as_aipos(robot):
    cfg = load_rsi("kroshu")
    assert list(cfg.protocol.send) == KROSHU_SEND
    _, res, resp = run_against(cfg, robot, _still, duration_s=0.2)
    assert res["cycles"] == 50 and len(resp.raw) >= 45
    q0_deg = np.rad2deg(cfg.emulator.q0_rad)
    for data, frame in zip(resp.raw, resp.rob, strict=True):
        fields = read_by_position(data)
        assert [tag for tag, _ in fields] == [*KROSHU_SEND, "IPOC"]
        (_, cart), (_, joints), (_, ext), (_, delay), (_, ipoc) = fields
        # what a position-based reader takes for the joints are the joints (the start
        # position, under zero correction), not a Cartesian pose in mm
        np.testing.assert_allclose(joints, q0_deg, atol=5e-5)  # deg: 4 decimals on the wire
        # mm and deg; the joints read are rounded to 1e-4 deg (~1e-3 mm at the flange)
        np.testing.assert_allclose(cart, rist_mm_deg(robot, np.deg2rad(joints)), atol=5e-3)
        assert ext == list(cfg.emulator.external_axes) == [0.0] * 6
        # and the codec reads the same datagram the same way
        np.testing.assert_allclose(np.rad2deg(frame.aipos_rad), joints, atol=1e-9)  # deg
        np.testing.assert_allclose(np.asarray(frame.rist[:3]) * 1e3, cart[:3], atol=1e-9)  # mm
        assert frame.rsol is None and frame.aspos_rad is None
        assert dict(frame.eipos) == {f"E{i}": 0.0 for i in range(1, 7)}
        assert [frame.delay, frame.ipoc] == [int(delay[0]), int(ipoc[0])]


def test_kroshu_layout_runs_against_the_server(robot):
    cfg = load_rsi("kroshu")
    a = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.01])  # rad/s^2 on A6

    def control(t, server):
        server.set_command("acc", a)

    server, _emu, res = run_loopback(cfg, robot, 1.0, control=control)
    assert res["cycles"] == 250 and not res["stopped"]
    assert server.counts["malformed"] == 0
    st = server.latest_state()
    assert st.cycle == res["sent"] == 250  # every datagram read and integrated
    # the server took its start position from AIPos (4 decimals of deg on the wire)
    np.testing.assert_allclose(st.q_start_rad, cfg.emulator.q0_rad, atol=1e-6)  # rad
    t = (st.cycle - 1) * 0.004  # s: IPOC time since the first datagram (answered AK = 0)
    np.testing.assert_allclose(st.ak_rad, 0.5 * a * t**2, rtol=1e-9, atol=1e-12)  # rad
    if res["replies"] < 0.9 * res["cycles"]:
        skip_if_emulator_stalled(_emu, f"{res['replies']} of {res['cycles']} replies in time")
    assert res["replies"] >= 0.9 * res["cycles"]


def test_emulate_command_with_the_kroshu_config(robot):
    sock = udp_socket()
    server = RsiServer(load_rsi("kroshu"), robot, sock=sock).start()
    try:
        host, port = sock.getsockname()
        r = CliRunner().invoke(
            app,
            [
                *("hil", "emulate", "--config", "kroshu", "--server", f"{host}:{port}"),
                *("--duration", "0.4", "--summary-json", "-"),
            ],
        )
    finally:
        server.close(stop_timeout_s=0.2)
        sock.close()
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    # both sides understood each other in the kroshu layout (how many replies came in time
    # depends on the machine's load: test_kroshu_layout_runs_against_the_server counts them)
    assert res["cycles"] == 100 and res["replies"] > 0
    assert res["malformed"] == res["wrong_type"] == res["wrong_ipoc"] == 0
    assert server.counts["malformed"] == 0 and 0 < server.counts["cycles"] <= res["sent"]
    assert rsi_threads_alive() == []


def test_emulator_config_is_checked():
    with pytest.raises(ConfigError, match=r"emulator\.external_axes: expected 6 values, got 2"):
        rsi_config(emulator={"external_axes": (0.0, 0.0)})
    with pytest.raises(ConfigError, match=r"external_axes\[3\]: must be within"):
        rsi_config(emulator={"external_axes": (0.0, 0.0, 0.0, 1e12, 0.0, 0.0)})
    with pytest.raises(ConfigError, match=r"protocol\.send: listed more than once: AIPos"):
        rsi_config(protocol={"send": ("AIPos", "Delay", "AIPos")})
    with pytest.raises(ConfigError, match=r"protocol\.receive: listed more than once: Stop"):
        rsi_config(protocol={"receive": ("Stop", "AK", "Stop")})
