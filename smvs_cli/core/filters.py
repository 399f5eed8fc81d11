"""IIR low-pass filter (Sec 11.1 vii) and backward differences (Sec 7.1). Pure, no clocks."""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike

from .spatial import Array

__all__ = ["BackwardDifference", "IIRLowPass", "iir_filter"]


def iir_filter(x: ArrayLike, pole: float = 0.4, y0: ArrayLike | None = None) -> Array:
    """y_k = pole y_{k-1} + (1 - pole) x_k along axis 0; y_{-1} = y0 (default x_0)."""
    x = np.asarray(x, dtype=float)
    y = np.empty_like(x)
    prev = x[0] if y0 is None else np.asarray(y0, dtype=float)
    for k in range(x.shape[0]):
        prev = pole * prev + (1.0 - pole) * x[k]
        y[k] = prev
    return y


@dataclasses.dataclass
class IIRLowPass:
    """First-order IIR low-pass, y_k = pole y_{k-1} + (1 - pole) x_k.

    The first sample initialises the state (no start-up transient from zero).
    """

    pole: float = 0.4
    state: Array | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.pole < 1.0:
            raise ValueError(f"IIR pole must be in [0, 1), got {self.pole}")

    def update(self, x: ArrayLike) -> Array:
        x = np.asarray(x, dtype=float)
        if self.state is None:
            self.state = x.copy()
        else:
            self.state = self.pole * self.state + (1.0 - self.pole) * x
        return self.state

    def reset(self) -> None:
        self.state = None


@dataclasses.dataclass
class BackwardDifference:
    """First and second backward differences of a sampled signal, step ``dt_s``.

    ``update(x)`` returns (xd, xdd): (x_k - x_{k-1})/dt and (x_k - 2 x_{k-1} + x_{k-2})/dt^2.
    Until enough samples exist the missing derivatives are zero.
    """

    dt_s: float
    _prev: Array | None = None
    _prev2: Array | None = None

    def __post_init__(self) -> None:
        if not self.dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {self.dt_s}")

    def update(self, x: ArrayLike) -> tuple[Array, Array]:
        x = np.asarray(x, dtype=float)
        xd = np.zeros_like(x) if self._prev is None else (x - self._prev) / self.dt_s
        if self._prev is None or self._prev2 is None:
            xdd = np.zeros_like(x)
        else:
            xdd = (x - 2.0 * self._prev + self._prev2) / self.dt_s**2
        self._prev2, self._prev = self._prev, x.copy()
        return xd, xdd
