"""coordinator.law.margins: condition (8) extended with the inner loop's lag; the config check."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from coordinator.errors import ConfigError, GainError
from coordinator.law import margins as mg
from coordinator.law.gains import (
    PROFILE_GAINS,
    LawAGains,
    LawBGains,
    profile_gains,
    profile_inner,
)
from coordinator.swarmfile import load_swarm, parse_swarm

ROOT = Path(__file__).resolve().parents[2]
PX4 = mg.INNER_LOOPS["px4"]
IDEAL = mg.InnerLoopModel("ideal", 1e4, 1.0, 0.0, 1e4, 1.0)


def test_an_ideal_inner_loop_gives_the_double_integrator_damping():
    """G = 1: poles of s^2 + k_v s + k_p; condition (8)'s boundary k_v^2 = 2 k_p is zeta 0.707."""
    m = mg.mode_margins(2.0, 2.0, IDEAL)
    assert m.damping == pytest.approx(1 / math.sqrt(2), abs=2e-3)
    # s^2 + 2 s + 2: |L(jw)| = 1 at w^4 = 4 w^2 + 4 -> w_c^2 = 2 + 2 sqrt(2)
    wc = math.sqrt(2 + 2 * math.sqrt(2))
    assert m.crossover_radps == pytest.approx(wc, rel=2e-3)
    assert m.phase_margin_deg == pytest.approx(math.degrees(math.atan2(2 * wc, 2)), abs=0.2)


def test_a_pure_delay_eats_the_phase_margin_at_the_crossover():
    """Same loop with 0.1 s of delay: the margin drops by w_c tau (rad); the delay margin is
    PM / w_c (how much more delay the loop takes)."""
    base = mg.mode_margins(2.0, 2.0, IDEAL)
    late = mg.mode_margins(2.0, 2.0, mg.InnerLoopModel("late", 1e4, 1.0, 0.1, 1e4, 1.0))
    drop = math.degrees(base.crossover_radps * 0.1)
    assert base.phase_margin_deg - late.phase_margin_deg == pytest.approx(drop, abs=0.3)
    assert late.delay_margin_s == pytest.approx(math.radians(late.phase_margin_deg) / 2.197, 0.01)
    # and the loop with exactly its delay margin added is on the edge: damping ~ 0
    edge = mg.InnerLoopModel("edge", 1e4, 1.0, 0.1 + late.delay_margin_s, 1e4, 1.0)
    assert abs(mg.mode_margins(2.0, 2.0, edge).damping) < 0.01


def test_poles_agree_with_a_time_domain_simulation_of_the_lagged_loop():
    """The slowest mode's decay from the Pade poles equals the decay of x'' = g theta with theta
    following k_v, k_p through PX4's delay and second-order lag (simulated, 1 ms Euler)."""
    k_v, k_p = 2.0, 1.8
    dt = 1e-3
    delay = round(PX4.delay_s / dt)
    wn, z = PX4.wn_radps, PX4.zeta
    x, v, th, om = 1.0, 0.0, 0.0, 0.0
    hist = [0.0] * (delay + 1)
    peaks = []
    for k in range(int(30 / dt)):
        cmd = -(k_v * v + k_p * x)
        hist.append(cmd)
        u = hist[-1 - delay]
        om += (wn * wn * (u - th) - 2 * z * wn * om) * dt
        th += om * dt
        v += th * dt
        x += v * dt
        if k % 10 == 0:
            peaks.append((k * dt, abs(x)))
    t = np.array([p[0] for p in peaks])
    ax = np.array([p[1] for p in peaks])
    late = (t > 10) & (t < 25)
    env = np.maximum.accumulate(ax[late][::-1])[::-1]
    rate = -np.polyfit(t[late], np.log(env), 1)[0]
    poles = mg.mode_poles(k_v, k_p, PX4)
    assert rate == pytest.approx(float(np.min(-poles.real)), rel=0.1)


def paper_triangle():
    sw = load_swarm(ROOT / "configs/swarms/paper-triangle.toml")
    return sw, sw.build_graph(None)


def test_the_paper_gains_hold_on_px4s_loop_and_the_profile_gains_keep_their_margins():
    """Printed figures (the report's): both laws, paper and px4 profiles, the paper's triangle."""
    _sw, g = paper_triangle()
    lap, w, ld, par = g.laplacian(), g.centroid_weights(), g.leader, tuple(g.parent_tree())
    for name, (a, b) in PROFILE_GAINS.items():
        model = mg.INNER_LOOPS[name]
        ma = mg.law_a_margins(a.k_pos, a.k_vel, a.k_cm, 64.0, lap, w, ld, model)
        mb = mg.law_b_margins(b.kappa, b.gamma, b.k_cm, lap, w, ld, par, model)
        print(f"{name}: law A {ma.describe()}; law B {mb.describe()}")
        if name == "px4":
            # px4's law A is the stiffest position loop PX4's lag allows (its trim offset goes as
            # 1 / k_pos; docs/sitl-figures.md): less damped, still a 0.25 s delay margin
            assert ma.damping >= 0.4 and ma.phase_margin_deg >= 28 and ma.delay_margin_s >= 0.24
            assert ma.score >= 1.0  # margins.py's own extended condition
            # its cruise m_pos / k_vel carries homes 5 m apart into the triangle within the
            # paper's 20 s form step; its levels need the px4 profile's 30 deg tilt limit
            assert a.m_pos / a.k_vel >= 1.0
            a.validate(profile_inner(["px4"]))
            with pytest.raises(GainError, match=r"exceeds tilt_max 0\.3142 rad"):
                a.validate(inner=None)
        elif name == "ardupilot":
            # ardupilot's law A trades damping (0.41 with an ideal loop, 0.37 on ArduCopter's)
            # for a low k_vel: its cruise speed m_pos / k_vel must carry homes 5 m apart into the
            # triangle within the paper's 20 s form step (docs/sitl-figures.md)
            assert ma.damping >= 0.35 and ma.phase_margin_deg >= 35 and ma.delay_margin_s >= 0.4
            assert ma.score >= 1.0
            assert a.m_pos / a.k_vel >= 0.9 > LawAGains().m_pos / LawAGains().k_vel
            a.validate(inner=None)  # (m_pos + m_vel) / k3 within the paper's pi/10 tilt bound
        else:
            assert ma.damping >= 0.45 and ma.phase_margin_deg >= 35
        if name == "px4":
            # px4's law B (kappa = gamma = k_cm = 1.75) trades damping for stiffness: each PX4
            # SITL vehicle's trim tilt theta costs a steady offset g theta / (kappa mu), 5.6 cm
            # per degree against 9.1 at kappa 1.25, gamma 1.5, k_cm 1.5, which the flights
            # confirm (docs/sitl-figures.md: hold 5-6 cm against 8.7-17.4); still a 0.15 s
            # delay margin and margins.py's own condition with score >= 1.25
            assert mb.damping >= 0.3 and mb.phase_margin_deg >= 28 and mb.delay_margin_s >= 0.14
            assert mb.score >= 1.25
        else:
            assert mb.damping >= 0.4 and mb.phase_margin_deg >= 35
    px4_a, px4_b = PROFILE_GAINS["px4"]
    # the px4 profile is stiffer in position than the paper's: a smaller velocity-bias gain
    assert px4_a.k_vel / (px4_a.k_pos * px4_a.k_cm) < LawAGains().k_vel / LawAGains().k_pos / 2
    assert px4_b.kappa > LawBGains().kappa


def test_profile_gains_by_autopilot():
    assert profile_gains(["px4", "auto"]) == PROFILE_GAINS["px4"]
    assert profile_gains(["ardupilot"]) == PROFILE_GAINS["ardupilot"]
    assert profile_gains(["px4", "ardupilot"]) == PROFILE_GAINS["paper"]


def test_stiffer_gains_are_refused_with_the_gain_and_margin_named():
    _sw, g = paper_triangle()
    with pytest.raises(GainError) as info:
        mg.check_laws(LawAGains(k_pos=20.0, k_vel=30.0), LawBGains(), 64.0, g, ["px4"])
    assert info.value.gain.startswith("a.")
    assert "phase margin" in info.value.reason and "px4 inner loop" in info.value.reason
    with pytest.raises(GainError) as info:
        mg.check_laws(LawAGains(), LawBGains(kappa=3.0, gamma=4.0), 64.0, g, ["auto"])
    assert info.value.gain.startswith("b.") and "unstable" in info.value.reason
    mg.check_laws(LawAGains(), LawBGains(), 64.0, g, ["px4", "ardupilot"])  # the paper's pass


def swarm_dict(law_a: dict, autopilot: str = "px4") -> dict:
    import tomllib

    data = tomllib.loads((ROOT / "configs/swarms/paper-triangle.toml").read_text())
    data["law"]["a"] = law_a
    del data["law"]["tilt_max_deg"]  # the paper's 18 deg: here the autopilot profile's
    for v in data["vehicle"]:
        v["autopilot"] = autopilot
    return data


def test_a_swarm_file_with_unstable_gains_is_refused_in_one_line_naming_the_gain():
    with pytest.raises(ConfigError) as info:
        parse_swarm(swarm_dict({"k_pos": 20.0, "k_vel": 30.0}), "swarm.toml")
    msg = str(info.value)
    print(msg)
    assert "\n" not in msg and "swarm.toml" in msg and "law.a.k_" in msg
    assert "damping ratio" in msg and "phase margin" in msg


def test_omitted_gains_come_from_the_autopilot_profile():
    sw = parse_swarm(swarm_dict({}), "swarm.toml")
    assert sw.law.a == PROFILE_GAINS["px4"][0]
    sw = parse_swarm(swarm_dict({}, "ardupilot"), "swarm.toml")
    assert sw.law.a == PROFILE_GAINS["ardupilot"][0]
    sw = parse_swarm(swarm_dict({"k_pos": 5.0}), "swarm.toml")  # a given gain overrides
    assert sw.law.a.k_pos == 5.0 and sw.law.a.k_cm == PROFILE_GAINS["px4"][0].k_cm


def test_every_shipped_swarm_passes_the_check():
    for path in sorted((ROOT / "configs/swarms").glob("*.toml")):
        load_swarm(path)


def test_the_integral_action_enters_the_margins_and_an_unstable_k_int_is_refused():
    """``k_p -> k_p (1 + k_int / s)``: each mode's loop is ``G (k_v s^2 + k_p s + k_i) / s^3``.
    With an ideal inner loop and law A's px4 gains a mode's poles are the roots of
    ``s^3 + k_v s^2 + k_p s + k_i``; the px4 profile's k_int keeps margins.py's condition; a large
    one is refused at load time in one line naming ``law.a.k_int`` / ``law.b.k_int``."""
    a, b = PROFILE_GAINS["px4"]
    # px4 flies law B's integral; law A's (0.3, margins.py's best) did not lower its hold on PX4
    # SITL (docs/sitl-figures.md), so the profile keeps 0 and it is checked here as a candidate
    assert a.k_int == 0 and b.k_int > 0
    a = replace(a, k_int=0.3)
    assert LawAGains().k_int == 0 and LawBGains().k_int == 0
    assert PROFILE_GAINS["paper"][0].k_int == 0 and PROFILE_GAINS["paper"][1].k_int == 0
    k_v, k_p, k_i = 2.0, 1.5, 0.6
    poles = mg.mode_poles(k_v, k_p, IDEAL, k_i)
    slow = sorted(poles, key=abs)[:3]
    np.testing.assert_allclose(
        np.sort_complex(np.array(slow)), np.sort_complex(np.roots([1, k_v, k_p, k_i])), atol=2e-3
    )
    _sw, g = paper_triangle()
    lap, w, ld, par = g.laplacian(), g.centroid_weights(), g.leader, tuple(g.parent_tree())
    ma0 = mg.law_a_margins(a.k_pos, a.k_vel, a.k_cm, 64.0, lap, w, ld, PX4)
    ma = mg.law_a_margins(a.k_pos, a.k_vel, a.k_cm, 64.0, lap, w, ld, PX4, k_int=a.k_int)
    mb0 = mg.law_b_margins(b.kappa, b.gamma, b.k_cm, lap, w, ld, par, PX4)
    mb = mg.law_b_margins(b.kappa, b.gamma, b.k_cm, lap, w, ld, par, PX4, k_int=b.k_int)
    print(f"px4 law A k_int {a.k_int}: {ma.describe()} (without: {ma0.describe()})")
    print(f"px4 law B k_int {b.k_int}: {mb.describe()} (without: {mb0.describe()})")
    # the integral's price: some damping and phase margin, never below the condition
    assert ma.score >= 1.0 and mb.score >= 1.0
    assert ma.phase_margin_deg <= ma0.phase_margin_deg + 0.5
    assert mb.phase_margin_deg <= mb0.phase_margin_deg + 0.5
    # and the slowest pole is the integral's (it removes the trim at that rate)
    assert 0.0 < ma.decay_per_s < ma0.decay_per_s and 0.0 < mb.decay_per_s < mb0.decay_per_s
    for law, gains in (("a", {"k_int": 1.0}), ("b", {"k_int": 3.0})):
        data = swarm_dict({})
        data["law"][law] = gains
        with pytest.raises(ConfigError) as info:
            parse_swarm(data, "swarm.toml")
        msg = str(info.value)
        print(msg)
        assert "\n" not in msg and f"swarm.toml: law.{law}.k_int:" in msg
        assert "damping ratio" in msg or "unstable" in msg
    # k_int < 0 is a bad value, 0 is off
    data = swarm_dict({"k_int": -0.1})
    with pytest.raises(ConfigError, match=r"law\.a\.k_int: must be >= 0"):
        parse_swarm(data, "swarm.toml")
    assert parse_swarm(swarm_dict({"k_int": 0.0}), "swarm.toml").law.a.k_int == 0.0


def test_a_file_with_its_own_gains_gets_no_profile_integral():
    """The profile's k_int was chosen for the profile's proportional gains: a file that writes
    its own gets the class default (0) unless it writes k_int too; the shipped paper files
    (their own gains, autopilot auto = px4) keep the paper's law exactly."""
    sw = parse_swarm(swarm_dict({"k_pos": 5.0}), "swarm.toml")
    assert sw.law.a.k_int == 0.0
    sw = parse_swarm(swarm_dict({"k_pos": 8.0, "k_vel": 15.0, "k_int": 0.1}), "swarm.toml")
    assert sw.law.a.k_int == 0.1
    assert load_swarm(ROOT / "configs/swarms/paper-triangle.toml").law.a.k_int == 0.0
    assert load_swarm(ROOT / "configs/swarms/paper-triangle.toml").law.b.k_int == 0.0
    px4 = load_swarm(ROOT / "configs/swarms/paper-triangle-px4.toml")
    assert (px4.law.a.k_int, px4.law.b.k_int) == (
        PROFILE_GAINS["px4"][0].k_int,
        PROFILE_GAINS["px4"][1].k_int,
    )


def test_the_disturbance_observer_follows_the_profile_as_the_integral_does():
    """The px4 profile's law A flies the observer (k_obs > 0); a file with its own proportional
    gains gets it off unless it writes k_obs too (the shipped paper files fly the paper's law);
    writing only k_obs (or only k_int) keeps the profile's other gains, integral included; a
    clip at or above the tilt limit is refused in one line."""
    prof_a, prof_b = PROFILE_GAINS["px4"]
    assert prof_a.k_obs > 0 and prof_b.k_int > 0
    px4 = load_swarm(ROOT / "configs/swarms/paper-triangle-px4.toml")
    assert px4.law.a.k_obs == prof_a.k_obs and px4.law.b.k_obs == prof_b.k_obs
    for name in ("paper-triangle.toml", "paper-chain.toml", "ten-random.toml"):
        sw = load_swarm(ROOT / "configs/swarms" / name)
        assert (sw.law.a.k_obs, sw.law.b.k_obs) == (0.0, 0.0), name
    assert parse_swarm(swarm_dict({"k_pos": 5.0}), "swarm.toml").law.a.k_obs == 0.0
    sw = parse_swarm(swarm_dict({"k_pos": 5.0, "k_obs": 1.5}), "swarm.toml")
    assert sw.law.a.k_obs == 1.5 and sw.law.a.k_pos == 5.0
    sw = parse_swarm(swarm_dict({"k_int": 0.2}), "swarm.toml")  # the profile's observer stays
    assert sw.law.a.k_obs == prof_a.k_obs and sw.law.a.k_int == 0.2
    data = swarm_dict({"k_obs": 1.0})
    data["law"]["b"] = {"k_obs": 1.0}  # law B: the profile's gains and integral, plus k_obs
    sw = parse_swarm(data, "swarm.toml")
    assert sw.law.a == replace(prof_a, k_obs=1.0)
    assert sw.law.b == replace(prof_b, k_obs=1.0)
    with pytest.raises(ConfigError) as info:
        parse_swarm(swarm_dict({"obs_max_rad": 5.0}), "swarm.toml")  # degrees meant
    msg = str(info.value)
    assert "\n" not in msg and "law.a.obs_max_rad: 5 rad must be below the tilt limit" in msg


def test_the_tilt_limit_comes_from_the_profile_or_the_file_and_bounds_the_levels():
    """``law.tilt_max_deg``: the profile's by default (gains.PROFILE_TILT_MAX_RAD), a file's own
    value in (0, 45] deg otherwise, with law A's levels held to ``m_pos + m_vel <= k3 tilt_max``
    and the observer's clip below it; the result is the inner loop the laws are built with
    (LawConfig.inner; tests/law/test_tilt_limit.py follows it to the attitude target)."""
    from coordinator.law.gains import PROFILE_TILT_MAX_RAD, TILT_MAX_DEG_LIMIT

    for ap in ("px4", "ardupilot"):
        sw = parse_swarm(swarm_dict({}, ap), "swarm.toml")
        assert sw.law.inner.tilt_max_rad == PROFILE_TILT_MAX_RAD[ap]
    assert PROFILE_TILT_MAX_RAD["px4"] == pytest.approx(math.radians(30.0))
    assert PROFILE_TILT_MAX_RAD["ardupilot"] == PROFILE_TILT_MAX_RAD["paper"] == math.pi / 10
    data = swarm_dict({"k_pos": 10.0, "k_vel": 16.0, "m_pos": 16.0, "m_vel": 17.4})
    data["law"]["tilt_max_deg"] = 18.0
    with pytest.raises(ConfigError) as info:  # 33.4 / 64 = 0.522 rad: above pi/10
        parse_swarm(data, "swarm.toml")
    msg = str(info.value)
    assert "\n" not in msg and "law.a.m_vel" in msg and "exceeds tilt_max 0.3142 rad" in msg
    data["law"]["tilt_max_deg"] = 25.0  # k3 tilt_max = 64 x 0.436 = 27.9 >= 13 + 14
    data["law"]["a"] = {"m_pos": 13.0, "m_vel": 14.0}
    sw = parse_swarm(data, "swarm.toml")
    assert sw.law.inner.tilt_max_rad == pytest.approx(math.radians(25.0))
    assert sw.law.inner.k_angle == 64.0 and sw.law.a.m_pos == 13.0
    data["law"]["tilt_max_deg"] = 4.0  # below the observer's 5 deg clip (k_obs on: profile's)
    data["law"]["a"] = {"k_obs": 1.0}
    with pytest.raises(ConfigError) as info:
        parse_swarm(data, "swarm.toml")
    assert "law.a.obs_max_rad" in str(info.value) and "below the tilt limit" in str(info.value)
    for bad, why in ((TILT_MAX_DEG_LIMIT + 1, "is above 45 deg"), (0.0, "positive")):
        data["law"] = {"tilt_max_deg": bad}
        with pytest.raises(ConfigError) as info:
            parse_swarm(data, "swarm.toml")
        msg = str(info.value)
        assert "\n" not in msg and "law.tilt_max_deg" in msg and why in msg, msg
