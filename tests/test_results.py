"""``smvs_cli.results.to_plain``: the one conversion of results to JSON-ready values."""

import dataclasses
import enum
import json
from pathlib import Path

import numpy as np

from smvs_cli.results import to_plain
from smvs_cli.rsi.emulator import EmulatorResult, Faults
from smvs_cli.rsi.stats import Percentiles, percentiles_ms


class Colour(enum.StrEnum):
    red = "red"


class Level(enum.IntEnum):
    high = 3


@dataclasses.dataclass(frozen=True)
class Inner:
    speed_m_s: np.float64
    where: Path


@dataclasses.dataclass(frozen=True)
class Outer:
    name: str
    colour: Colour
    level: Level
    inner: Inner
    samples: np.ndarray
    parts: tuple[Inner, ...]
    by_key: dict[int, float]


def test_nested_dataclasses_enums_paths_and_numpy_become_the_literal_json():
    inner = Inner(np.float64(1.5), Path("/tmp/x.json"))
    obj = Outer("a", Colour.red, Level.high, inner, np.array([1, 2]), (inner,), {7: float("nan")})
    expected = {
        "name": "a",
        "colour": "red",
        "level": 3,
        "inner": {"speed_m_s": 1.5, "where": "/tmp/x.json"},
        "samples": [1, 2],
        "parts": [{"speed_m_s": 1.5, "where": "/tmp/x.json"}],
        "by_key": {"7": None},
    }
    plain = to_plain(obj)
    assert plain == expected
    # exactly the types json writes: the text reads back to the same values
    assert json.loads(json.dumps(plain, allow_nan=False)) == expected
    assert type(plain["colour"]) is str and type(plain["level"]) is int
    assert type(plain["inner"]["speed_m_s"]) is float
    assert list(plain) == [f.name for f in dataclasses.fields(Outer)]  # declaration order


def test_percentiles_in_ms_against_a_sorted_sample():
    # 1..1000 ms: numpy's linear percentile of k/1000 s is 1 + (n - 1) q / 100 ms
    p = percentiles_ms(np.arange(1, 1001) * 1e-3)
    assert p.n == 1000
    assert abs(p.p50 - 500.5) < 1e-9  # ms
    assert abs(p.p99 - 990.01) < 1e-9  # ms
    assert abs(p.p999 - 999.001) < 1e-9  # ms
    assert abs(p.max - 1000.0) < 1e-9 and abs(p.mean - 500.5) < 1e-9  # ms
    assert to_plain(percentiles_ms(np.array([]))) == {
        "n": 0, "p50": None, "p99": None, "p999": None, "max": None, "mean": None
    }  # fmt: skip


def _fake_result() -> EmulatorResult:
    pct = Percentiles(3, 0.1, 0.2, 0.3, 0.4, 0.15)
    counts = dict.fromkeys(
        ("cycles", "replies", "lost", "late", "malformed", "wrong_type", "wrong_ipoc",
         "duplicate_replies", "sent", "dropped_tx", "delayed_tx", "duplicated_tx",
         "reordered_tx", "corrupted_tx", "overruns", "send_errors"), 2
    )  # fmt: skip
    res = EmulatorResult(
        **counts, max_consecutive_lost=1, stopped=True, stop_reason="timeout",
        rtt_ms=pct, send_delay_ms=pct, q_final_deg=(1.0,) * 6, q_setpoint_final_deg=(2.0,) * 6,
        ak_final_deg=(0.5,) * 6, q0_deg=(0.0,) * 6, max_step_deg=0.01, max_vel_deg_s=2.5,
        max_acc_deg_s2=10.0, holdon=1, timeout_cycles=100, sentype="ImFree",
        realtime="SCHED_FIFO 50", kernel_rx_stamps=True, faults=Faults(drop=0.1),
    )  # fmt: skip
    return res


def test_emulator_result_comes_back_from_its_json():
    res = _fake_result()
    text = json.dumps(to_plain(res))
    assert EmulatorResult.from_plain(json.loads(text)) == res
