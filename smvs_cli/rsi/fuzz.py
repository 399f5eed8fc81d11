"""Datagram fuzzing of the RSI server's cycle function (no sockets): generators and a checker.

:func:`mutated_datagrams` yields valid ``<Rob>`` datagrams (increasing IPOC) and mutations of
them (bit flips, truncation, injected tokens such as ``<!DOCTYPE`` or ``nan``, duplicated or
swapped pieces, oversized padding, random bytes, foreign senders). :func:`fuzz_server` feeds
them to :meth:`RsiServer.process` and checks that nothing escapes: no exception, every reply a
valid ``<Sen>`` with the right Type and the datagram's IPOC, reply IPOCs strictly increasing,
the correction within its cap and never changing by more than the step bound and the velocity
limit over the IPOC advance since the previous reply, and every datagram accounted for.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from ..core.robot import RobotModel
from .codec import RsiProtocolError, build_rob, parse_rob, parse_sen
from .config import RsiConfig
from .server import RsiServer

__all__ = ["PEER", "fuzz_server", "mutate", "mutated_datagrams", "valid_rob"]

PEER = ("127.0.0.1", 50000)
OTHER = ("127.0.0.1", 50001)

TOKENS = [
    b"<!DOCTYPE Rob>",
    b'<!ENTITY a "b">',
    b"<!--",
    b"<![CDATA[x]]>",
    b"&a;",
    b"&amp;",
    b"&#0;",
    b"&#x110000;",
    b"nan",
    b"inf",
    b"-inf",
    b"1e999",
    b"-0",
    b"99999999999999999999999",
    b'"',
    b"'",
    b"<",
    b">",
    b"/>",
    b"</Rob>",
    b"<Rob>",
    b"<IPOC>",
    b"</IPOC>",
    b"<IPOC>1</IPOC>",
    b'<AIPos A1="1"/>',
    b'<Delay D="-1"/>',
    b"\x00",
    b"\xff\xfe",
    b"\xc3\x28",
    b"<?xml version='1.0' encoding='utf-16'?>",
    b' A1="0"',
    b" Type=",
]


def valid_rob(ipoc: int, rng: np.random.Generator, q0_deg: np.ndarray) -> bytes:
    q = q0_deg + rng.normal(0.0, 0.5, 6)
    pose = rng.normal(0.0, 300.0, 6)
    order = ["RIst", "RSol", "AIPos", "ASPos", "Delay"]
    if rng.random() < 0.3:
        rng.shuffle(order)
    return build_rob(
        ipoc,
        send=order,
        rist_mm_deg=pose.tolist(),
        rsol_mm_deg=pose.tolist(),
        aipos_deg=q.tolist(),
        aspos_deg=q.tolist(),
        delay=int(rng.integers(0, 3)),
    )


def mutate(data: bytes, rng: np.random.Generator) -> bytes:
    """One random mutation of ``data`` (may, rarely, leave it valid)."""
    b = bytearray(data)
    n = len(b)
    if n < 2:
        return data + TOKENS[int(rng.integers(0, len(TOKENS)))]
    op = int(rng.integers(0, 10))
    if op == 0:  # bit flips
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(0, n))
            b[i] ^= 1 << int(rng.integers(0, 8))
    elif op == 1:  # truncation
        del b[int(rng.integers(0, n)) :]
    elif op == 2:  # injected token
        i = int(rng.integers(0, n + 1))
        b[i:i] = TOKENS[int(rng.integers(0, len(TOKENS)))]
    elif op == 3:  # a token replaces a piece
        i = int(rng.integers(0, n))
        j = min(n, i + int(rng.integers(1, 12)))
        b[i:j] = TOKENS[int(rng.integers(0, len(TOKENS)))]
    elif op == 4:  # duplicated piece
        i = int(rng.integers(0, n))
        j = min(n, i + int(rng.integers(1, 60)))
        b[j:j] = b[i:j]
    elif op == 5:  # swapped halves
        i = int(rng.integers(1, n))
        b = b[i:] + b[:i]
    elif op == 6:  # oversized
        b[5:5] = b" " * int(rng.integers(2048, 5000))
    elif op == 7:  # random bytes
        b = bytearray(rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8).tobytes())
    elif op == 8:  # a number replaced by a strange one
        i = data.find(b'="', int(rng.integers(0, n)))
        if i >= 0:
            j = data.find(b'"', i + 2)
            b[i + 2 : j] = TOKENS[int(rng.integers(8, 14))]
    else:  # several mutations at once
        out = data
        for _ in range(int(rng.integers(2, 5))):
            out = mutate(out, rng)
        return out
    return bytes(b)


def mutated_datagrams(
    n: int, seed: int, q0_deg: np.ndarray, ipoc_start: int = 1000
) -> Iterator[tuple[bytes, Any]]:
    """``n`` (datagram, sender) pairs: ~40 % valid, ~55 % mutated, ~5 % from a foreign peer."""
    rng = np.random.default_rng(seed)
    ipoc = ipoc_start
    yield valid_rob(ipoc, rng, q0_deg), PEER  # lock onto PEER
    for _ in range(n - 1):
        ipoc += 4
        data = valid_rob(ipoc, rng, q0_deg)
        r = rng.random()
        if r < 0.55:
            data = mutate(data, rng)
        yield data, (OTHER if r > 0.95 else PEER)


def fuzz_server(
    cfg: RsiConfig,
    robot: RobotModel,
    datagrams: Iterable[tuple[bytes, Any]],
    seed: int = 0,
) -> dict[str, Any]:
    """Feed ``datagrams`` to a fresh server's cycle function; count what came out."""
    server = RsiServer(cfg, robot)
    rng = np.random.default_rng(seed)
    cap = np.deg2rad(cfg.server.max_correction_deg) + 1e-12
    step = np.deg2rad(cfg.server.max_step_deg)  # rad per configured cycle
    v_max = robot.qd_max_rad_s * cfg.server.vel_scale
    rounding = 1e-6 * np.pi / 180  # rad: the wire's 6 decimals of a degree
    cycle_ms = round(cfg.protocol.cycle_s * 1000)
    a_max = robot.qdd_max_rad_s2
    out: dict[str, Any] = {
        "fed": 0,
        "replies": 0,
        "invalid_replies": 0,
        "exceptions": 0,
        "first_problem": None,
        "max_step_deg": 0.0,
    }
    last_ak: np.ndarray | None = None
    last_ipoc = -1
    now = time.monotonic()
    t0 = time.perf_counter()
    for data, addr in datagrams:
        out["fed"] += 1
        if out["fed"] % 50 == 1:  # a fresh command of random kind and size
            kind = ("acc", "jerk", "vel")[int(rng.integers(0, 3))]
            server.set_command(kind, rng.normal(0.0, 1.0, 6) * a_max, stamp=now)
        now += cfg.protocol.cycle_s
        if out["fed"] % 50 == 0:
            server.set_command("acc", np.zeros(6), stamp=now)
        try:
            reply = server.process(data, addr, now)
        except Exception as exc:  # the thing that must never happen
            out["exceptions"] += 1
            out["first_problem"] = out["first_problem"] or f"{type(exc).__name__}: {exc}"
            continue
        if reply is None:
            continue
        out["replies"] += 1
        problem = None
        try:
            sen = parse_sen(reply)
            rob = parse_rob(data, cfg.protocol.max_datagram_bytes)
            ak = np.deg2rad(sen.ak_deg)
            if sen.type != cfg.protocol.sentype:
                problem = f"reply Type {sen.type!r}"
            elif sen.ipoc != rob.ipoc:
                problem = f"reply IPOC {sen.ipoc} for datagram IPOC {rob.ipoc}"
            elif sen.ipoc <= last_ipoc:
                problem = f"reply IPOC {sen.ipoc} not after the previous reply's {last_ipoc}"
            elif np.any(np.abs(ak) > cap):
                problem = f"correction {sen.ak_deg} beyond the cap"
            elif last_ak is not None:
                adv_ms = sen.ipoc - last_ipoc
                d = np.abs(ak - last_ak)
                if np.any(d > step * adv_ms / cycle_ms + rounding):
                    problem = f"correction step {np.rad2deg(d).max()} deg in {adv_ms} ms"
                elif np.any(d > v_max * adv_ms * 1e-3 + rounding):
                    problem = (
                        f"correction faster than v_max: {np.rad2deg(d).max()} deg in {adv_ms} ms"
                    )
                per_cycle = float(np.rad2deg(d).max()) * cycle_ms / adv_ms
                out["max_step_deg"] = max(out["max_step_deg"], per_cycle)
            last_ak = ak
            last_ipoc = sen.ipoc
        except RsiProtocolError as exc:
            problem = f"invalid reply: {exc}"
        if problem is not None:
            out["invalid_replies"] += 1
            out["first_problem"] = out["first_problem"] or problem
    out["seconds"] = time.perf_counter() - t0
    c = server.counts
    out.update({k: v for k, v in c.items() if k != "replies"})
    out["accounted"] = c["cycles"] + c["malformed"] + c["dropped"] + c["out_of_order"] + c["ahead"]
    out["last_error"] = server.last_error
    return out
