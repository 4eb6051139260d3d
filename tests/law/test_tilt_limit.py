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


def test_a_files_larger_tilt_limit_lets_larger_levels_reach_the_attitude_target():
    """tilt_max_deg 30 with m_pos 16, m_vel 17.4: the target tilts (16 + 17.4) / 64 = 29.9 deg;
    the same levels are refused at the paper's 18 deg (test_margins); law B's command reaches
    g tan(30 deg) and no further."""
    law = {"kind": "A", "tilt_max_deg": 30.0,
           "a": {"k_pos": 10.0, "k_vel": 16.0, "m_pos": 16.0, "m_vel": 17.4}}  # fmt: skip
    sw = _px4_swarm(law)
    st = law_settings(sw)
    assert st.outer.tilt_max_rad == pytest.approx(math.radians(30.0))
    tilt = _tilt_rad(kernel.cycle(FLOATS, st, _far_follower()))
    assert tilt == pytest.approx(33.4 / 64.0, abs=1e-6)
    assert math.degrees(tilt) > 29.8
    stb = law_settings(sw, "B")
    out = kernel.cycle(FLOATS, stb, _far_follower())
    acc = float(np.hypot(out.acc_x, out.acc_y))
    assert acc == pytest.approx(stb.g_mps2 * math.tan(math.radians(30.0)), rel=1e-9)
    assert _tilt_rad(out) == pytest.approx(math.radians(30.0), abs=1e-6)
    st18 = law_settings(_px4_swarm({"kind": "B"}), "B")
    acc18 = float(np.hypot(*kernel.cycle(FLOATS, st18, _far_follower())[:2]))
    assert acc18 == pytest.approx(st18.g_mps2 * math.tan(PROFILE_TILT_MAX_RAD["px4"]), rel=1e-9)
