"""Fixed-size sample buffers and percentile summaries for the RSI timing statistics."""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["Percentiles", "Ring", "percentiles_ms"]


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

    def since(self, start: int, end: int | None = None) -> tuple[np.ndarray, int]:
        """The samples numbered ``start`` (the ``total`` a reader saw before) up to ``end``
        (default: the total now), in order, and that end: what a reader on another thread has
        not seen yet, in O(new samples). The writer stores a sample before it counts it, so
        everything below the total read first is complete; samples the ring has overwritten
        are gone."""
        n = self._n if end is None else end
        buf = self._buf
        cap = buf.shape[0]
        start = max(start, n - cap)
        if start >= n:
            return np.zeros(0), n
        lo, hi = start % cap, n % cap or cap
        if lo < hi:
            return buf[lo:hi].copy(), n
        return np.concatenate([buf[lo:], buf[:hi]]), n


@dataclasses.dataclass(frozen=True)
class Percentiles:
    """A timing summary, all in milliseconds except ``n`` (the sample count); every
    statistic is None when there are no samples."""

    n: int
    p50: float | None
    p99: float | None
    p999: float | None
    max: float | None
    mean: float | None


def percentiles_ms(samples_s: np.ndarray | Ring) -> Percentiles:
    """``n``, p50, p99, p99.9, max and mean of samples in seconds, in milliseconds."""
    x = samples_s.values() if isinstance(samples_s, Ring) else np.asarray(samples_s, dtype=float)
    if x.size == 0:
        return Percentiles(0, None, None, None, None, None)
    p50, p99, p999 = np.percentile(x, [50.0, 99.0, 99.9]) * 1e3
    return Percentiles(
        n=int(x.size),
        p50=float(p50),
        p99=float(p99),
        p999=float(p999),
        max=float(x.max() * 1e3),
        mean=float(x.mean() * 1e3),
    )
