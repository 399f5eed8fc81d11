"""Fixed-size sample buffers and percentile summaries for the RSI timing statistics."""

from __future__ import annotations

import numpy as np

__all__ = ["Ring", "percentiles_ms"]


class Ring:
    """A preallocated ring of float64 samples (seconds): O(1) append, no allocation per cycle."""

    __slots__ = ("_buf", "_n")

    def __init__(self, capacity: int) -> None:
        self._buf = np.zeros(int(capacity))
        self._n = 0

    def append(self, x: float) -> None:
        buf = self._buf
        buf[self._n % buf.shape[0]] = x
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, self._buf.shape[0])

    @property
    def total(self) -> int:
        """Samples appended over the lifetime (may exceed the capacity)."""
        return self._n

    def values(self) -> np.ndarray:
        """The retained samples (the most recent ``capacity``), a copy."""
        return self._buf[: len(self)].copy()


def percentiles_ms(samples_s: np.ndarray | Ring) -> dict[str, float | int | None]:
    """``{n, p50, p99, p999, max, mean}`` in milliseconds (None where there are no samples)."""
    x = samples_s.values() if isinstance(samples_s, Ring) else np.asarray(samples_s, dtype=float)
    if x.size == 0:
        return {"n": 0, "p50": None, "p99": None, "p999": None, "max": None, "mean": None}
    p50, p99, p999 = np.percentile(x, [50.0, 99.0, 99.9]) * 1e3
    return {
        "n": int(x.size),
        "p50": float(p50),
        "p99": float(p99),
        "p999": float(p999),
        "max": float(x.max() * 1e3),
        "mean": float(x.mean() * 1e3),
    }
