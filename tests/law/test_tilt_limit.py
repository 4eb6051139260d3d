"""The swarm file's tilt limit (``law.tilt_max_deg``) is the bound of the attitude targets sent.

From the file through :func:`coordinator.commands.swarmrun.law_settings` (what every agent
flies) to the kernel's attitude target: a far-off follower moving away from its slot commands
law A's largest tilt ``(m_pos + m_vel) / k3``, which the tilt limit must let through, and law
B's command is clipped to ``g tan(tilt_max)``. The px4 file's limit is the px4 profile's.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coordinator.commands.swarmrun import law_settings
from coordinator.config import SwarmConfig
from coordinator.law import kernel
from coordinator.law.gains import PROFILE_TILT_MAX_RAD
from coordinator.law.kernel import AgentIn
from coordinator.law.ops import FLOATS
from coordinator.swarmfile import parse_swarm

ROOT = Path(__file__).resolve().parents[2]
PX4_FILE = ROOT / "configs/swarms/paper-triangle-px4.toml"


def _px4_swarm(law: dict[str, object] | None = None) -> SwarmConfig:
    data = tomllib.loads(PX4_FILE.read_text())
    if law is not None:
        data["law"] = law
    return parse_swarm(data, "swarm.toml")


def _far_follower() -> AgentIn:
    """A follower 20 m north of its slot, moving north at 5 m/s, one neighbour at its own slot
    (law B: the neighbour's xi there and the parent's xi' 0); the observer re-seeded, its
    estimate 0."""
    z = dict.fromkeys(AgentIn._fields, 0.0)
    z.update(pn=20.0, vn=5.0, pd=-2.0, n_nb=1.0, w_lead=1.0)  # dt_s 0: the observer re-seeds
    return AgentIn(**z)


def _tilt_rad(out: kernel.AgentOut) -> float:
    """The attitude target's tilt from vertical (rad): ``acos(1 - 2 (q_x^2 + q_y^2))``."""
    return math.acos(1.0 - 2.0 * (out.q_x**2 + out.q_y**2))


def test_the_px4_files_limit_is_the_profiles_and_law_as_largest_tilt_fits_inside():
    sw = _px4_swarm()
    st = law_settings(sw, "A")
    assert st.inner.tilt_max_rad == PROFILE_TILT_MAX_RAD["px4"] == st.outer.tilt_max_rad
    out = kernel.cycle(FLOATS, st, _far_follower())
    a = st.a
    expect = min((a.m_pos + a.m_vel) / st.inner.k_angle, st.inner.tilt_max_rad)
    assert _tilt_rad(out) == pytest.approx(expect, abs=1e-6)


@pytest.mark.parametrize(
    ("tilt_deg", "m_pos", "m_vel"), [(18.0, 8.0, 12.0), (30.0, 16.0, 17.4), (40.0, 16.0, 17.4)]
)
def test_the_files_tilt_limit_bounds_both_laws_targets(tilt_deg, m_pos, m_vel):
    """The file's tilt_max_deg reaches the attitude target: law A's largest tilt is its levels'
    ``(m_pos + m_vel) / k3`` (inside the limit: 20 / 64 = 17.9 deg at 18, 33.4 / 64 = 29.9 deg
    at 30 and 40), law B's command is clipped to ``g tan(tilt_max)`` (so its target tilts
    exactly the limit)."""
    law = {"kind": "A", "tilt_max_deg": tilt_deg,
           "a": {"k_pos": 10.0, "k_vel": 16.0, "m_pos": m_pos, "m_vel": m_vel}}  # fmt: skip
    sw = _px4_swarm(law)
    st = law_settings(sw)
    limit = math.radians(tilt_deg)
    assert st.inner.tilt_max_rad == pytest.approx(limit) == st.outer.tilt_max_rad
    tilt = _tilt_rad(kernel.cycle(FLOATS, st, _far_follower()))
    assert tilt == pytest.approx((m_pos + m_vel) / 64.0, abs=1e-6) and tilt <= limit
    stb = law_settings(sw, "B")
    out = kernel.cycle(FLOATS, stb, _far_follower())
    acc = float(np.hypot(out.acc_x, out.acc_y))
    assert acc == pytest.approx(stb.g_mps2 * math.tan(limit), rel=1e-9)
    assert _tilt_rad(out) == pytest.approx(limit, abs=1e-6)
