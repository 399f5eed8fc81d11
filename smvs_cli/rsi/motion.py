"""The RSI server's per-cycle integration of the control command into the axis correction.

Pure numpy, no IO and no clock: one :meth:`CorrectionIntegrator.step` per RSI cycle of ``dt_s``.
The state is the correction ``p`` (rad, from the start position: ``RSI_ON(#ABSOLUTE)``), its
velocity ``v`` and acceleration ``a``. Whatever the command, every step

- clamps the commanded acceleration (and jerk) to the configured limits,
- tracks a velocity command with bounded acceleration,
- clamps the velocity to ``v_max``,
- keeps the velocity inside a braking envelope, so that the correction can always come to rest
  inside ``[lo, hi]`` with deceleration ``a_brake`` (a position limit is never hit at speed),
- bounds the change of ``p`` per cycle by ``max_step`` and clamps ``p`` into ``[lo, hi]``.

:meth:`stop_step` brings the joints to rest with bounded deceleration and bounded jerk (a safe
stop), then holds them. Neither ever makes ``p`` jump.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["KINDS", "CorrectionIntegrator"]

KINDS = ("acc", "jerk", "vel")


def _vec(x: ArrayLike, name: str) -> np.ndarray:
    v = np.array(x, dtype=float).reshape(-1)
    if v.shape != (6,):
        raise ValueError(f"{name}: expected 6 values, got shape {np.shape(x)}")
    return v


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
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        self.dt = float(dt_s)
        self.lo = np.minimum(_vec(lo_rad, "lo_rad"), 0.0)
        self.hi = np.maximum(_vec(hi_rad, "hi_rad"), 0.0)
        self.v_max = _vec(v_max, "v_max")
        self.a_max = _vec(a_max, "a_max")
        self.j_max = _vec(j_max, "j_max")
        self.a_stop = np.minimum(_vec(a_stop, "a_stop"), self.a_max)
        self.max_step = _vec(max_step, "max_step")
        for name in ("v_max", "a_max", "j_max", "a_stop", "max_step"):
            if not np.all(getattr(self, name) > 0):
                raise ValueError(f"{name} must be > 0")
        # The envelope brakes with half the acceleration limit: following it never needs more
        # than a_max, even with the discretisation.
        self.a_brake = 0.5 * self.a_max
        self.p = np.zeros(6)
        self.v = np.zeros(6)
        self.a = np.zeros(6)

    # ------------------------------------------------------------------ helpers

    def _brake_speed(self, d: np.ndarray, v_toward: np.ndarray) -> np.ndarray:
        """Largest next speed towards a limit at distance ``d`` from which the correction can
        still stop in time with ``a_brake``, given the current speed ``v_toward`` towards it:
        (v0 + v1) dt / 2 + v1^2 / (2 a_brake) <= d (trapezoidal steps)."""
        ab, dt = self.a_brake, self.dt
        d_rest = np.maximum(d - 0.5 * dt * v_toward, 0.0)
        return ab * (np.sqrt(0.25 * dt * dt + 2.0 * d_rest / ab) - 0.5 * dt)

    def _finish(self, v_new: np.ndarray, a_new: np.ndarray, jerk_mode: bool) -> np.ndarray:
        p, v, a, dt = self.p, self.v, self.a, self.dt
        v_lim = np.clip(v_new, -self.v_max, self.v_max)
        v_lim = np.clip(
            v_lim, -self._brake_speed(p - self.lo, -v), self._brake_speed(self.hi - p, v)
        )
        # never more than the acceleration limit, whatever asked for it
        v_lim = np.clip(v_lim, v - self.a_max * dt, v + self.a_max * dt)
        limited = v_lim != v_new
        if np.any(limited):
            a_new = np.where(limited, (v_lim - v) / dt, a_new)
            jerk_mode = False
        if jerk_mode:
            # exact for a piecewise-linear acceleration (cubic position)
            dp = 0.5 * dt * (v + v_lim) - (dt * dt / 12.0) * (a_new - a)
        else:
            dp = 0.5 * dt * (v + v_lim)
        p_new = np.clip(p + np.clip(dp, -self.max_step, self.max_step), self.lo, self.hi)
        clamped = np.abs((p_new - p) - dp) > 1e-15
        if np.any(clamped):  # a bound took over: the velocity is what the position did
            v_lim = np.where(clamped, (p_new - p) / dt, v_lim)
            a_new = np.where(clamped, (v_lim - v) / dt, a_new)
        self.p, self.v, self.a = p_new, v_lim, np.clip(a_new, -self.a_max, self.a_max)
        return self.p

    # ------------------------------------------------------------------ steps

    def step(self, kind: str, value: ArrayLike) -> np.ndarray:
        """One cycle under a command: ``acc`` (rad/s^2), ``jerk`` (rad/s^3) or ``vel`` (rad/s).

        Returns the new correction ``p`` (rad), shape (6,).
        """
        u = np.asarray(value, dtype=float)
        dt, v, a = self.dt, self.v, self.a
        if kind == "acc":
            a_new = np.clip(u, -self.a_max, self.a_max)
            return self._finish(v + a_new * dt, a_new, jerk_mode=False)
        if kind == "jerk":
            j = np.clip(u, -self.j_max, self.j_max)
            a_new = np.clip(a + j * dt, -self.a_max, self.a_max)
            return self._finish(v + 0.5 * (a + a_new) * dt, a_new, jerk_mode=True)
        if kind == "vel":
            dv = self.a_max * dt
            v_new = np.clip(u, v - dv, v + dv)
            return self._finish(v_new, (v_new - v) / dt, jerk_mode=False)
        raise ValueError(f"unknown command kind {kind!r} (one of {', '.join(KINDS)})")

    def stop_step(self) -> np.ndarray:
        """One cycle of the safe stop: decelerate with bounded jerk to rest, then hold.

        Per axis, with speed u = |v| and deceleration d (acceleration against the motion), the
        next deceleration is the largest one, within one jerk step of the current and at most
        ``a_stop``, from which ramping the deceleration back to zero at the jerk limit still
        ends at zero speed: u - (d0 + d1) dt / 2 - d1^2 / (2 j) - d1 dt / 2 >= 0. So the speed
        falls monotonically (once the deceleration has built up) and the acceleration reaches
        zero together with the velocity.
        """
        dt, v, a, j = self.dt, self.v, self.a, self.j_max
        if not (np.any(v) or np.any(a)):
            return self.p
        s = np.sign(v)
        u = np.abs(v)
        d0 = -a * s
        room = np.maximum(u - 0.5 * dt * d0, 0.0)
        d_star = j * (np.sqrt(dt * dt + 2.0 * room / j) - dt)
        lower = d0 - j * dt
        upper = np.maximum(np.minimum(d0 + j * dt, self.a_stop), lower)
        d1 = np.clip(d_star, lower, upper)
        u1 = u - 0.5 * dt * (d0 + d1)
        done = (u1 <= 1e-12) | (s == 0)
        v_new = np.where(done, 0.0, s * u1)
        a_new = np.where(done, 0.0, -s * d1)
        return self._finish(v_new, a_new, jerk_mode=False)

    @property
    def at_rest(self) -> bool:
        return not (np.any(self.v) or np.any(self.a))
