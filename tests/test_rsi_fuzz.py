"""Fuzzing the server's cycle function (codec + integration, no sockets): >= 10,000 datagrams.

Nothing may escape: no exception, every reply a valid <Sen> with the right Type and IPOC, the
correction inside its cap and never stepping more than the bound, every datagram counted.
"""

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from smvs_cli.config.rsi import load_rsi
from smvs_cli.rsi.codec import build_rob, build_sen, parse_rob, parse_sen
from smvs_cli.rsi.fuzz import PEER, TOKENS, fuzz_server, mutated_datagrams
from smvs_cli.rsi.server import RsiServer

CFG = load_rsi()
# small statistics rings: a fresh server per hypothesis example stays cheap
CFG_SMALL = dataclasses.replace(CFG, server=dataclasses.replace(CFG.server, stats_capacity=64))
Q0_DEG = np.rad2deg(np.asarray(CFG.emulator.q0_rad))


def _assert_clean(res):
    assert res.exceptions == 0, res.first_problem
    assert res.invalid_replies == 0, res.first_problem
    assert res.accounted == res.fed  # every datagram counted exactly once
    assert res.replies == res.cycles


def test_seeded_mutation_fuzz_10000_datagrams(robot):
    res = fuzz_server(CFG, robot, mutated_datagrams(10_000, seed=7, q0_deg=Q0_DEG), seed=7)
    _assert_clean(res)
    assert res.fed == 10_000
    # the mix exercised every path
    assert res.cycles > 3000 and res.malformed > 3000 and res.dropped > 300
    assert res.max_step_deg <= CFG.server.max_step_deg + 1e-6  # deg


# --------------------------------------------------------------------------- hypothesis

_num = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.sampled_from(["", " ", "1e5", "-0", ".5", "5.", "1_0", "0x10", "١"]),
)
_attr_names = st.sampled_from(["A1", "A2", "A3", "A4", "A5", "A6", "X", "Y", "Z", "A", "B", "C"])
_tags = st.sampled_from(["RIst", "RSol", "AIPos", "ASPos", "EIPos", "Delay", "IPOC", "Tech", "x"])


@st.composite
def rob_like(draw):
    """Structurally plausible <Rob> documents with arbitrary attribute and text values."""
    parts = []
    for tag in draw(st.lists(_tags, max_size=7)):
        if tag == "IPOC":
            parts.append(f"<IPOC>{draw(_num)}</IPOC>")
        elif tag == "Delay":
            parts.append(f'<Delay D="{draw(_num)}"/>')
        else:
            attrs = draw(st.dictionaries(_attr_names, _num, max_size=7))
            parts.append(f"<{tag} " + " ".join(f'{k}="{v}"' for k, v in attrs.items()) + "/>")
    root = draw(st.sampled_from(["Rob", "Sen", "rob"]))
    return f'<{root} Type="KUKA">{"".join(parts)}</{root}>'.encode()


@st.composite
def mutated_valid(draw):
    """A valid datagram (increasing IPOC) with byte-level edits chosen by hypothesis."""
    ipoc = draw(st.integers(0, 2**63 - 1))
    q = draw(st.lists(st.floats(-400, 400), min_size=6, max_size=6))
    data = bytearray(build_rob(ipoc, rist_mm_deg=q, rsol_mm_deg=q, aipos_deg=q, aspos_deg=q))
    for kind, pos, val in draw(
        st.lists(
            st.tuples(st.integers(0, 3), st.integers(0, 10_000), st.integers(0, 10_000)),
            max_size=4,
        )
    ):
        i = pos % (len(data) + 1)
        if kind == 0 and data:
            data[i % len(data)] = val % 256
        elif kind == 1:
            del data[i:]
        elif kind == 2:
            data[i:i] = TOKENS[val % len(TOKENS)]
        else:
            data[i:i] = bytes([val % 256]) * (val % 7)
    return bytes(data)


def _server(robot):
    server = RsiServer(CFG_SMALL, robot)
    # lock onto PEER with a valid first datagram, and give it a command to integrate
    first = build_rob(0, aipos_deg=Q0_DEG.tolist())
    assert server.process(first, PEER, 0.0) is not None
    server.set_command("acc", np.full(6, 100.0), stamp=1e18)  # never stale here
    return server


def _check_one(server, data, now):
    kinds = ("cycles", "malformed", "out_of_order", "ahead", "dropped")
    before = sum(server.counts[k] for k in kinds)
    last_ak = server.latest_state().ak_rad
    last_ipoc = server.latest_state().ipoc
    reply = server.process(data, PEER, now)
    after = sum(server.counts[k] for k in kinds)
    assert after == before + 1  # counted exactly once
    if reply is None:
        return
    sen = parse_sen(reply)  # a valid <Sen>, or this raises
    assert sen.type == CFG.protocol.sentype
    assert sen.ipoc == parse_rob(data).ipoc and sen.ipoc > last_ipoc
    cycles = (sen.ipoc - last_ipoc) / 4  # IPOC advance in 4 ms cycles
    step = np.abs(np.deg2rad(sen.ak_deg) - np.asarray(last_ak))
    # rad, per cycle advanced (+ wire rounding)
    assert np.all(step <= np.deg2rad(CFG.server.max_step_deg) * cycles + 1e-8)
    assert np.all(np.abs(sen.ak_deg) <= np.asarray(CFG.server.max_correction_deg) + 1e-6)  # deg


def _settings(n):
    return settings(
        max_examples=n,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )


# 600 + 1000 + 2000 hypothesis examples, with the 10,000 seeded ones above: 13,600 datagrams
@_settings(600)
@given(data=rob_like())
def test_hypothesis_structured_datagrams(robot, data):
    _check_one(_server(robot), data, 1.0)


@_settings(1000)
@given(data=mutated_valid())
def test_hypothesis_mutated_datagrams(robot, data):
    _check_one(_server(robot), data, 1.0)


@_settings(2000)
@given(data=st.binary(max_size=3000))
def test_hypothesis_random_bytes(robot, data):
    _check_one(_server(robot), data, 1.0)


# --------------------------------------------------------------------------- the checker


def _faulty_server(rewrite):
    class Faulty(RsiServer):
        def process(self, data, addr, now):
            reply = super().process(data, addr, now)
            return None if reply is None else rewrite(reply)

    return Faulty


def _bad_ak(reply):
    s = parse_sen(reply)
    return build_sen(s.type, s.ipoc, (CFG.server.max_correction_deg[0] + 0.01, *s.ak_deg[1:]))


@pytest.mark.parametrize(
    ("rewrite", "needle"),
    [
        (lambda r: r.replace(b'Type="ImFree"', b'Type="Other"'), "reply Type 'Other'"),
        (lambda r: r.replace(b"<IPOC>", b"<IPOC>9"), "for datagram IPOC"),
        (lambda r: r[:-3], "invalid reply"),
        (_bad_ak, "beyond the cap"),
    ],
    ids=["type", "ipoc", "truncated", "cap"],
)
def test_the_checker_catches_a_faulty_server(robot, monkeypatch, rewrite, needle):
    """fuzz_server's checks are independent of the server: a reply spoiled after process()
    is reported (so a clean run means something)."""
    from smvs_cli.rsi import fuzz

    monkeypatch.setattr(fuzz, "RsiServer", _faulty_server(rewrite))
    res = fuzz_server(CFG, robot, mutated_datagrams(300, seed=3, q0_deg=Q0_DEG), seed=3)
    assert res.invalid_replies == res.replies > 0
    assert needle in res.first_problem


def test_the_checker_catches_a_correction_step_beyond_the_bound(robot, monkeypatch):
    """Every other reply's A1 correction moved by 2 max_step_deg: the step check reports it."""
    from smvs_cli.rsi import fuzz

    seen = []

    def jump(reply):
        s = parse_sen(reply)
        seen.append(s.ipoc)
        bump = 2 * CFG.server.max_step_deg * (len(seen) % 2)
        return build_sen(s.type, s.ipoc, (s.ak_deg[0] + bump, *s.ak_deg[1:]))

    monkeypatch.setattr(fuzz, "RsiServer", _faulty_server(jump))
    datagrams = ((build_rob(1000 + 4 * k, aipos_deg=Q0_DEG.tolist()), PEER) for k in range(20))
    res = fuzz_server(CFG, robot, datagrams, seed=1)
    assert res.replies == 20 and res.invalid_replies >= 9
    assert res.first_problem.startswith("correction step")
