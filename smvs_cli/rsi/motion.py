"""The RSI server's per-cycle integration of the control command into the axis correction.

Pure numpy, no IO and no clock: one :meth:`CorrectionIntegrator.step` per answered RSI cycle,
over the time the controller's IPOC advanced (``dt``; by default the configured cycle ``dt_s``).
The state is the correction ``p`` (rad, from the start position: ``RSI_ON(#ABSOLUTE)``), its
velocity ``v`` and acceleration ``a``. Whatever the command, every step

- clamps the commanded acceleration (and jerk) to the configured limits,
- tracks a velocity command with bounded acceleration,
- clamps the velocity to ``v_max``,
- keeps the velocity inside a braking envelope, so that the correction can always come to rest
  inside ``[lo, hi]`` with deceleration ``a_brake`` (a position limit is never hit at speed),
- bounds the change of ``p`` by ``max_step`` per configured cycle (scaled by ``dt / dt_s``) and
  clamps ``p`` into ``[lo, hi]``.

:meth:`stop_step` brings the joints to rest with bounded deceleration and bounded jerk (a safe
stop), then holds them. Neither ever makes ``p`` jump.

Written per axis in plain Python floats, not numpy: on six numbers a numpy ufunc costs more
in call overhead than the arithmetic, and this runs inside the 4 ms reply deadline.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError

__all__ = ["KINDS", "CorrectionIntegrator"]

KINDS = ("acc", "jerk", "vel")


def _vec(x: ArrayLike, name: str) -> list[float]:
    v = np.array(x, dtype=float).reshape(-1)
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        raise InputError(f"{name}: expected 6 finite values, got {x!r}")
    return [float(e) for e in v]


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class CorrectionIntegrator:
    """Integrate acceleration (twice), jerk (three times) or velocity (once) into ``p``.

    Parameters
    ----------
    dt_s : float
        The RSI cycle.
    lo_rad, hi_rad : array_like, shape (6,)
        Bounds of the correction (rad, relative to the start); ``lo <= 0 <= hi``.
    v_max, a_max : array_like, shape (6,)
        Velocity (rad/s) and acceleration (rad/s^2) limits, > 0.
    j_max : array_like, shape (6,)
        Jerk limit (rad/s^3) of a jerk command and of the safe stop.
    a_stop : array_like, shape (6,)
        Deceleration of the safe stop (rad/s^2), <= a_max.
    max_step : array_like, shape (6,)
        Largest change of ``p`` in one cycle (rad).

    Attributes
    ----------
    p, v, a : list of 6 float
        Correction (rad), its velocity (rad/s) and acceleration (rad/s^2).
    """

    def __init__(
        self,
        dt_s: float,
        lo_rad: ArrayLike,
        hi_rad: ArrayLike,
        v_max: ArrayLike,
        a_max: ArrayLike,
        j_max: ArrayLike,
        a_stop: ArrayLike,
        max_step: ArrayLike,
    ) -> None:
        if not dt_s > 0:
            raise InputError(f"dt_s must be > 0, got {dt_s}")
        self.dt = float(dt_s)
        self.lo = [min(x, 0.0) for x in _vec(lo_rad, "lo_rad")]
        self.hi = [max(x, 0.0) for x in _vec(hi_rad, "hi_rad")]
        self.v_max = _vec(v_max, "v_max")
        self.a_max = _vec(a_max, "a_max")
        self.j_max = _vec(j_max, "j_max")
        self.a_stop = [min(s, m) for s, m in zip(_vec(a_stop, "a_stop"), self.a_max, strict=True)]
        self.max_step = _vec(max_step, "max_step")
        for name in ("v_max", "a_max", "j_max", "a_stop", "max_step"):
            if not all(x > 0 for x in getattr(self, name)):
                raise InputError(f"{name} must be > 0")
        # The envelope brakes with half the acceleration limit, leaving headroom for the
        # discretisation and for whatever the command does meanwhile.
        self.a_brake = [0.5 * x for x in self.a_max]
        self.p = [0.0] * 6
        self.v = [0.0] * 6
        self.a = [0.0] * 6

    # ------------------------------------------------------------------ one axis

    def _brake_speed(self, i: int, d: float, v_toward: float, dt: float) -> float:
        """Largest next speed towards a limit at distance ``d`` from which axis ``i`` can still
        stop in time with ``a_brake``, given its current speed ``v_toward`` towards it:
        (v0 + v1) dt / 2 + v1^2 / (2 a_brake) <= d (trapezoidal steps)."""
        ab = self.a_brake[i]
        d_rest = d - 0.5 * dt * v_toward
        if d_rest <= 0.0:
            return 0.0
        return ab * (math.sqrt(0.25 * dt * dt + 2.0 * d_rest / ab) - 0.5 * dt)

    def _finish(self, i: int, v_new: float, a_new: float, jerk_mode: bool, dt: float) -> None:
        p, v, a = self.p[i], self.v[i], self.a[i]
        vm, am = self.v_max[i], self.a_max[i]
        v_lim = _clamp(v_new, -vm, vm)
        v_lim = _clamp(
            v_lim,
            -self._brake_speed(i, p - self.lo[i], -v, dt),
            self._brake_speed(i, self.hi[i] - p, v, dt),
        )
        # never more than the acceleration limit, whatever asked for it
        v_lim = _clamp(v_lim, v - am * dt, v + am * dt)
        if v_lim != v_new:
            a_new = (v_lim - v) / dt
            jerk_mode = False
        if jerk_mode:
            # exact for a piecewise-linear acceleration (cubic position)
            dp = 0.5 * dt * (v + v_lim) - (dt * dt / 12.0) * (a_new - a)
        else:
            dp = 0.5 * dt * (v + v_lim)
        ms = self.max_step[i] * dt / self.dt
        p_new = _clamp(p + _clamp(dp, -ms, ms), self.lo[i], self.hi[i])
        if abs((p_new - p) - dp) > 1e-15:  # a bound took over: velocity = what p did
            v_lim = (p_new - p) / dt
            a_new = (v_lim - v) / dt
        self.p[i] = p_new
        self.v[i] = v_lim
        self.a[i] = _clamp(a_new, -am, am)

    # ------------------------------------------------------------------ steps

    def step(self, kind: str, value: Sequence[float], dt: float | None = None) -> list[float]:
        """One cycle under a command: ``acc`` (rad/s^2), ``jerk`` (rad/s^3) or ``vel`` (rad/s),
        over ``dt`` seconds (default: the configured cycle; 0 leaves the state unchanged).

        Returns the new correction ``p`` (rad), 6 values (the integrator's own list).
        """
        if kind not in KINDS:
            raise InputError(f"unknown command kind {kind!r} (one of {', '.join(KINDS)})")
        dt = self.dt if dt is None else dt
        if not dt > 0:
            return self.p
        for i in range(6):
            u = float(value[i])
            v, a, am = self.v[i], self.a[i], self.a_max[i]
            if kind == "acc":
                a_new = _clamp(u, -am, am)
                self._finish(i, v + a_new * dt, a_new, False, dt)
            elif kind == "jerk":
                jm = self.j_max[i]
                a_new = _clamp(a + _clamp(u, -jm, jm) * dt, -am, am)
                self._finish(i, v + 0.5 * (a + a_new) * dt, a_new, True, dt)
            else:
                dv = am * dt
                v_new = _clamp(u, v - dv, v + dv)
                self._finish(i, v_new, (v_new - v) / dt, False, dt)
        return self.p

    def stop_step(self, dt: float | None = None) -> list[float]:
        """One cycle (``dt`` s, default the configured one) of the safe stop: decelerate with
        bounded jerk to rest, then hold.

        Per axis, with speed u = |v| and deceleration d (acceleration against the motion), the
        next deceleration is the largest one, within one jerk step of the current and at most
        ``a_stop``, from which ramping the deceleration back to zero at the jerk limit still
        ends at zero speed: u - (d0 + d1) dt / 2 - d1^2 / (2 j) - d1 dt / 2 >= 0. So the speed
        falls monotonically (once the deceleration has built up) and the acceleration reaches
        zero together with the velocity.
        """
        dt = self.dt if dt is None else dt
        if not dt > 0:
            return self.p
        for i in range(6):
            v, a = self.v[i], self.a[i]
            if v == 0.0 and a == 0.0:
                continue
            if v == 0.0:
                v_new = a_new = 0.0
            else:
                j = self.j_max[i]
                s = 1.0 if v > 0 else -1.0
                u = abs(v)
                d0 = -a * s
                room = max(u - 0.5 * dt * d0, 0.0)
                d_star = j * (math.sqrt(dt * dt + 2.0 * room / j) - dt)
                lower = d0 - j * dt
                upper = max(min(d0 + j * dt, self.a_stop[i]), lower)
                d1 = _clamp(d_star, lower, upper)
                u1 = u - 0.5 * dt * (d0 + d1)
                if u1 <= 1e-12:
                    v_new = a_new = 0.0
                else:
                    v_new, a_new = s * u1, -s * d1
            self._finish(i, v_new, a_new, False, dt)
        return self.p

    def at_bound(self, tol: float = 1e-7) -> int | None:
        """The first axis (0-based) whose correction sits on ``lo`` or ``hi`` (within ``tol``
        rad), or None. A start on (or beyond) a bound counts: that axis is on it from the
        beginning."""
        for i in range(6):
            p = self.p[i]
            if p >= self.hi[i] - tol or p <= self.lo[i] + tol:
                return i
        return None

    @property
    def at_rest(self) -> bool:
        return not (any(self.v) or any(self.a))
