"""Horizontal velocity from the vehicle's own position: a filtered finite difference.

Why (measured on PX4 SITL, issue 13): PX4's EKF horizontal velocity (LOCAL_POSITION_NED vx, vy)
disagrees with the derivative of its own position by 0.1-0.5 m/s for tens of seconds. The
formation law damps on velocity, so a velocity bias ``b`` leaves each vehicle settled off its slot
by about ``k_vel * b / k_pos``. Differentiating the position the law regulates removes that bias:
whatever the estimator's position is, its derivative is consistent with it.

The filter (one per vehicle, on the vehicle's own clock ``time_boot_ms``)
------------------------------------------------------------------------
The finite difference ``r_k = (p_k - p_{k-1}) / dt_k`` of the position ``p`` (m) over the time
step ``dt_k = t_k - t_{k-1}`` (s, from ``time_boot_ms``) goes through a first-order low-pass of time
constant ``tau`` (s), ``tau dv/dt = r - v``, discretised by backward Euler::

    a_k = dt_k / (tau + dt_k)
    v_k = v_{k-1} + a_k (r_k - v_{k-1})

- DC gain 1: a constant velocity ramp is estimated exactly (the difference of a ramp is its slope).
- Step response: after a velocity step the error decays as ``(1 - a)^k``, i.e. ``exp(-t / tau)``
  for ``dt << tau``; 63 % of the step after ``tau``.
- Lag: a ramp in velocity (constant acceleration ``acc``) is followed ``tau + dt / 2`` late
  (``tau`` from the low-pass, ``dt / 2`` from the finite difference): error ``acc (tau + dt/2)``.
- Noise gain: white position noise of standard deviation ``sigma_p`` (m), sampled every ``dt``,
  gives velocity noise ``sigma_v = sigma_p (a / dt) sqrt(2 / (2 - a))`` (the impulse response of
  ``a (1 - z^-1) / (dt (1 - (1 - a) z^-1))`` has squared sum ``(a / dt)^2 2 / (2 - a)``), which is
  ``sigma_p / tau`` (1/s) for ``dt << tau``; at 50 Hz and tau = 0.1 s the gain is 8.7 /s: 1 mm
  of position noise is 8.7 mm/s of velocity noise.

Time: a sample with the same ``time_boot_ms`` as the previous one changes nothing (a repeat); a
``time_boot_ms`` that goes backwards (the autopilot rebooted) resets the filter, which then starts
again from the velocity given with that sample (the autopilot's own), as on the first sample.

Pure arithmetic (no I/O, no clock): the tracker feeds it (:mod:`coordinator.link.translate`).
"""

from __future__ import annotations

import math

#: the default time constant (s): 5 samples of PX4's 50 Hz LOCAL_POSITION_NED; the inner loop's
#: own lag is 56 ms + 1 / (zeta wn) ~ 0.17 s, so 0.1 s adds little to it
DEFAULT_TAU_S = 0.1

#: where the velocity of the horizontal axes comes from: the autopilot's (LOCAL_POSITION_NED vx,
#: vy) or the derivative of its position (this module)
VELOCITY_SOURCES = ("autopilot", "position")


class PositionDerivative:
    """First-order low-pass of the finite difference of a 2D position (see the module docstring).

    :meth:`update` takes the time (s, the vehicle's own clock) and the position (m) and returns the
    estimated velocity (m/s). ``tau_s`` is the time constant (s, > 0)."""

    __slots__ = ("_p", "_t_s", "_v", "resets", "tau_s")

    def __init__(self, tau_s: float = DEFAULT_TAU_S) -> None:
        if not (math.isfinite(tau_s) and tau_s > 0.0):
            raise ValueError(f"tau_s must be a positive number of seconds, got {tau_s!r}")
        self.tau_s = tau_s
        self._t_s = math.nan
        self._p = (0.0, 0.0)
        self._v = (0.0, 0.0)
        #: how many times the time went backwards (each one a reset)
        self.resets = 0

    def reset(self) -> None:
        """Forget the history: the next :meth:`update` starts the filter again."""
        self._t_s = math.nan

    def update(
        self, t_s: float, x_m: float, y_m: float, vx0_mps: float = 0.0, vy0_mps: float = 0.0
    ) -> tuple[float, float]:
        """Fold the position ``(x_m, y_m)`` at time ``t_s``; return the velocity (m/s).

        ``vx0_mps, vy0_mps`` (the autopilot's velocity with this sample) seed the estimate on the
        first sample and after a reset; otherwise they are not used. A non-finite position
        returns the previous estimate and leaves the filter as it was."""
        if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(t_s)):
            return self._v
        t_prev = self._t_s
        if not t_prev <= t_s:  # first sample (nan), or the clock went backwards
            if t_prev == t_prev:  # not nan: backwards
                self.resets += 1
            self._t_s = t_s
            self._p = (x_m, y_m)
            vx0 = vx0_mps if math.isfinite(vx0_mps) else 0.0
            vy0 = vy0_mps if math.isfinite(vy0_mps) else 0.0
            self._v = (vx0, vy0)
            return self._v
        dt = t_s - t_prev
        if dt == 0.0:
            return self._v
        a = dt / (self.tau_s + dt)
        px, py = self._p
        vx, vy = self._v
        self._v = (vx + a * ((x_m - px) / dt - vx), vy + a * ((y_m - py) / dt - vy))
        self._p = (x_m, y_m)
        self._t_s = t_s
        return self._v


def noise_gain_per_s(tau_s: float, dt_s: float) -> float:
    """Velocity noise per position noise, ``sigma_v / sigma_p`` (1/s), for white position noise
    sampled every ``dt_s`` (see the module docstring): ``(a / dt) sqrt(2 / (2 - a))``."""
    a = dt_s / (tau_s + dt_s)
    return a / dt_s * math.sqrt(2.0 / (2.0 - a))
