"""The scalar quaternion -> Euler conversion the vehicle applies to each SET_ATTITUDE_TARGET
equals the vectorised one."""

from __future__ import annotations

import numpy as np

from coordinator.law.frames import quat_wxyz_to_euler, quat_wxyz_to_euler_scalar


def test_scalar_quaternion_to_euler_equals_the_vectorised_one() -> None:
    rng = np.random.default_rng(4)
    qs = rng.normal(size=(500, 4)) * rng.uniform(0.5, 2.0, (500, 1))  # not unit: normalised
    qs[0] = [np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]  # pitch +90 deg: the clip
    ref = quat_wxyz_to_euler(qs)
    got = np.array([quat_wxyz_to_euler_scalar(*map(float, q)) for q in qs])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
