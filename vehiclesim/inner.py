"""An autopilot's closed attitude/thrust loop as vehiclesim flies it, vectorised over N vehicles.

The models are :data:`coordinator.law.margins.INNER_LOOPS` (one place for the numbers; the
coordinator's gain check reads the same ones). Per roll/pitch axis the realised angle follows the
target through a transport delay ``tau`` and a second-order lag::

    angle'' = wn^2 (angle_d(t - tau) - angle) - 2 zeta wn angle'

which is :func:`vehiclesim.attitude.attitude_torque`'s law with ``k_angle = wn^2``,
``k_rate = 2 zeta wn`` (:func:`inner_gains`; saturation levels wide enough to stay linear over the
tilt bound) fed with the delayed target (:class:`InnerLoopState`). Yaw likewise with ``yaw_wn``,
``yaw_zeta`` and ``tau + yaw_delay_s``. The specific thrust goes through ``thrust_delay_s`` and a
first-order lag ``thrust_lag_s`` (``F' = (F_d - F) / T``, exact per step).

The ``paper`` model is the paper's saturated inner loop itself: :func:`inner_gains` returns the
gains unchanged and nothing is delayed. The delay line runs at the physics rate: ``tau`` is rounded
to whole steps (4 ms at 250 Hz).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.law.margins import INNER_LOOPS, InnerLoopModel
from vehiclesim.params import InnerLoopGains

FloatArray = NDArray[np.float64]

# linear over +-1 rad of attitude error and +-10 rad/s of rate: wider than any flight here
_LINEAR_ANGLE_RAD = 1.0
_LINEAR_RATE_RADPS = 10.0


def model(name: str) -> InnerLoopModel:
    """The inner-loop model called ``name`` (``paper``, ``px4``, ``ardupilot``)."""
    try:
        return INNER_LOOPS[name]
    except KeyError:
        choices = ", ".join(INNER_LOOPS)
        raise ValueError(f"unknown inner loop {name!r}: choose {choices}") from None


def inner_gains(base: InnerLoopGains, m: InnerLoopModel) -> InnerLoopGains:
    """``base`` with the roll/pitch/yaw gains of model ``m`` (``base`` itself for ``paper``)."""
    if m.name == "paper":
        return base
    k_angle = m.wn_radps**2
    k_rate = 2.0 * m.zeta * m.wn_radps
    k_yaw = m.yaw_wn_radps**2
    k_yaw_rate = 2.0 * m.yaw_zeta * m.yaw_wn_radps
    m_angle = k_angle * _LINEAR_ANGLE_RAD
    m_yaw = k_yaw * math.pi
    return replace(
        base,
        k_angle=k_angle,
        k_rate=k_rate,
        m_angle=m_angle,
        m_rate=max(k_rate * _LINEAR_RATE_RADPS, 1.01 * m_angle),
        k_yaw=k_yaw,
        k_yaw_rate=k_yaw_rate,
        m_yaw=m_yaw,
        m_yaw_rate=max(k_yaw_rate * _LINEAR_RATE_RADPS, 1.01 * m_yaw),
    )


class InnerLoopState:
    """The delay lines and the thrust lag of N vehicles (see the module doc).

    :meth:`step` takes this physics step's targets and returns the ones the vehicle's attitude law
    acts on now. Before the line has filled, the oldest target is the first one given.
    """

    def __init__(self, n: int, m: InnerLoopModel, dt_s: float) -> None:
        self.n = n
        self.model = m
        self.dt_s = dt_s
        self.steps_att = round(m.delay_s / dt_s)
        self.steps_yaw = round((m.delay_s + m.yaw_delay_s) / dt_s)
        self.steps_thrust = round(m.thrust_delay_s / dt_s)
        depth = max(self.steps_att, self.steps_yaw, self.steps_thrust) + 1
        self._buf = np.zeros((depth, n, 4))
        self._head = -1
        self._filled = False
        self.thrust_mps2 = np.zeros(n)
        self._alpha = 1.0 - math.exp(-dt_s / m.thrust_lag_s) if m.thrust_lag_s > 0 else 1.0

    @property
    def passthrough(self) -> bool:
        """True when nothing is delayed or lagged (the paper's loop)."""
        return self._buf.shape[0] == 1 and self._alpha == 1.0

    def step(
        self, roll_d: ArrayLike, pitch_d: ArrayLike, yaw_d: ArrayLike, thrust_mps2: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(roll_d, pitch_d, yaw_d, thrust) after the delays and the thrust lag, each ``(N,)``."""
        depth = self._buf.shape[0]
        self._head = (self._head + 1) % depth
        row = self._buf[self._head]
        row[:, 0] = roll_d
        row[:, 1] = pitch_d
        row[:, 2] = yaw_d
        row[:, 3] = thrust_mps2
        if not self._filled:
            self._buf[:] = row
            self.thrust_mps2 = row[:, 3].copy()
            self._filled = True

        def past(k: int, col: int) -> FloatArray:
            return self._buf[(self._head - k) % depth, :, col].copy()

        thrust_in = past(self.steps_thrust, 3)
        self.thrust_mps2 = self.thrust_mps2 + self._alpha * (thrust_in - self.thrust_mps2)
        return (
            past(self.steps_att, 0),
            past(self.steps_att, 1),
            past(self.steps_yaw, 2),
            self.thrust_mps2.copy(),
        )

    def reset(self, mask: ArrayLike) -> None:
        """Forget the history of the vehicles in ``mask`` (disarmed: the next target fills it)."""
        mk = np.asarray(mask, dtype=bool)
        if mk.any() and self._filled:
            self._buf[:, mk, :] = self._buf[self._head, mk, :]
            self.thrust_mps2[mk] = self._buf[self._head, mk, 3]
