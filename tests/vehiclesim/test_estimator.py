"""vehiclesim's estimator error (vehiclesim.estimator): the model against the recorded SITL
traces, the dynamics untouched, and what a vehiclesim started with ``--estimator`` reports over a
real UDP socket.

Tolerances: over 20 vehicles x 2000 s (about 450 of the slowest correlation times) the
model's own RMS is within 3 % of its parameter; against the recording (3 vehicles x 99 s, about
25 correlation times per axis: its own RMS is uncertain by about 15 %) the model's position RMS
per axis within 20 %, velocity RMS within 20 %, the 1/e time of the position error's
autocorrelation within 20 %.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from tests.ports import free_udp_block
from tests.vehiclesim.test_endpoint_px4 import Client
from vehiclesim import estimator
from vehiclesim.params import VehicleParams

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
DT_S = 0.02


def _acf_1e_s(x: np.ndarray, dt: float = DT_S, max_s: float = 15.0) -> float:
    """The first lag (s) where the autocorrelation of the columns of ``x`` (pooled, each
    column's mean removed) falls below 1/e."""
    x = x - x.mean(axis=0)
    v = np.mean(x * x)
    for k in range(1, int(max_s / dt)):
        if np.mean(x[:-k] * x[k:]) / v < math.exp(-1.0):
            return k * dt
    return math.inf


def _simulate(model: estimator.EstimatorModel, n: int, seconds: float, seed: int = 7):
    est = estimator.EstimatorError(n, model, np.random.default_rng(seed))
    steps = round(seconds / DT_S)
    pos = np.empty((steps, n, 3))
    vel = np.empty((steps, n, 3))
    for k in range(steps):
        est.step(DT_S)
        pos[k] = est.pos_err_m
        vel[k] = est.vel_err_mps
    return pos, vel


def _independent(model: estimator.EstimatorModel) -> estimator.EstimatorModel:
    """``model`` without its shared part (every vehicle an independent sample of it)."""
    axes = tuple(dataclasses.replace(a, common=0.0) for a in model.axes)
    return dataclasses.replace(model, axes=axes)  # type: ignore[arg-type]


def _recorded(name: str) -> tuple[np.ndarray, np.ndarray]:
    d = np.load(DATA / name)
    e = (d["est"].astype(float) - d["truth"].astype(float)) / 1000.0
    return e[..., :3], e[..., 3:]


def test_model_holds_its_own_parameters_over_a_long_seeded_run():
    model = _independent(estimator.PX4_SIH)  # the shared part: test_the_shared_part_...
    pos, vel = _simulate(model, 20, 2000.0)
    for k, ax in enumerate(model.axes):
        rms_p = np.sqrt(np.mean(pos[..., k] ** 2))
        assert rms_p == pytest.approx(ax.sigma_p_m, rel=0.03), (k, rms_p)
        want_v = math.hypot(ax.wn_radps * ax.sigma_p_m, ax.sigma_b_mps)
        assert np.sqrt(np.mean((vel[..., k] - ax.bias_mps) ** 2)) == pytest.approx(
            want_v, rel=0.03
        ), k
        # the oscillator's autocorrelation at 1, 2, 5 and 10 s, within 0.05
        wd = ax.wn_radps * math.sqrt(1 - ax.zeta**2)
        x = pos[..., k]
        for lag_s in (1.0, 2.0, 5.0, 10.0):
            m = round(lag_s / DT_S)
            got = np.mean(x[:-m] * x[m:]) / np.mean(x * x)
            s = ax.zeta * ax.wn_radps
            want = math.exp(-s * lag_s) * (math.cos(wd * lag_s) + s / wd * math.sin(wd * lag_s))
            assert got == pytest.approx(want, abs=0.05), (k, lag_s, got, want)
    # deterministic for a seed, different for another
    a, _ = _simulate(model, 2, 5.0, seed=3)
    b, _ = _simulate(model, 2, 5.0, seed=3)
    c, _ = _simulate(model, 2, 5.0, seed=4)
    assert np.array_equal(a, b) and not np.allclose(a, c)


def test_exact_discretisation_is_independent_of_the_step():
    """250 Hz and 10 Hz steps give the same statistics (exact, not Euler)."""
    model = _independent(estimator.PX4_SIH)
    for dt in (0.004, 0.1):
        est = estimator.EstimatorError(200, model, np.random.default_rng(1))
        for _ in range(round(20.0 / dt)):
            est.step(dt)
        rms = np.sqrt(np.mean(est.pos_err_m**2, axis=0))
        want = [a.sigma_p_m for a in model.axes]
        assert np.allclose(rms, want, rtol=0.15), (dt, rms)


@pytest.mark.parametrize(
    ("model", "trace"),
    [(estimator.PX4_SIH, "px4_sitl_estimator.npz")],
)
def test_model_matches_the_recorded_sitl_error(model, trace):
    rec_p, rec_v = _recorded(trace)
    rec_p = rec_p - rec_p.mean(axis=0)  # each vehicle's frame offset
    sim_p, sim_v = _simulate(model, 20, 600.0)
    for k in range(3):
        rp, sp = np.sqrt(np.mean(rec_p[..., k] ** 2)), np.sqrt(np.mean(sim_p[..., k] ** 2))
        assert sp == pytest.approx(rp, rel=0.20), (k, sp, rp)
        rv = np.sqrt(np.mean((rec_v[..., k] - rec_v[..., k].mean(axis=0)) ** 2))
        sv = np.sqrt(np.mean((sim_v[..., k] - sim_v[..., k].mean()) ** 2))
        assert sv == pytest.approx(rv, rel=0.20), (k, sv, rv)
        assert _acf_1e_s(sim_p[..., k]) == pytest.approx(_acf_1e_s(rec_p[..., k]), rel=0.20), k


def _pair_corr(x: np.ndarray) -> float:
    """Mean correlation between the columns (vehicles) of ``x`` (T, N)."""
    c = np.corrcoef(x.T)
    return float(c[np.triu_indices(x.shape[1], 1)].mean())


def test_the_shared_part_correlates_vehicles_as_recorded():
    """PX4 SITL instances err alike (east 0.62): the model's cross-vehicle correlation per axis
    is its ``common`` and within 0.1 of the recording's (whose own uncertainty, over 25
    correlation times, is about 0.2)."""
    rec_p, _ = _recorded("px4_sitl_estimator.npz")
    sim_p, _ = _simulate(estimator.PX4_SIH, 6, 1000.0)
    for k, ax in enumerate(estimator.PX4_SIH.axes):
        got = _pair_corr(sim_p[..., k])
        assert got == pytest.approx(ax.common, abs=0.05), (k, got)
        assert got == pytest.approx(_pair_corr(rec_p[..., k] - rec_p[..., k].mean(0)), abs=0.1)


def test_ardupilot_model_is_the_recorded_steady_velocity_bias():
    _, rec_v = _recorded("ardupilot_sitl_estimator.npz")
    _, vel = _simulate(estimator.ARDUPILOT_SITL, 3, 10.0)
    bias = [a.bias_mps for a in estimator.ARDUPILOT_SITL.axes]
    assert np.allclose(vel, bias)  # steady, every vehicle alike
    assert np.allclose(rec_v.mean(axis=0), bias, atol=0.002)  # each instance's mean, 2 mm/s
    assert np.all(rec_v.std(axis=0) < 0.005)  # steady: < 5 mm/s about it


def test_unknown_or_invalid_models_are_refused():
    with pytest.raises(KeyError):
        estimator.make("kalman", 1, np.random.default_rng(0))
    assert estimator.make("none", 3, np.random.default_rng(0)) is None
    bad = estimator.EstimatorModel("bad", (estimator.AxisError(0.1, 1.0, 1.0, 0.0, 1.0),) * 3)
    with pytest.raises(ValueError, match="axis N"):
        estimator.EstimatorError(1, bad, np.random.default_rng(0))


def _last(msgs, name):
    return [m for m in msgs if m.get_type() == name][-1]


def test_the_dynamics_are_untouched_and_the_report_is_truth_plus_error():
    """Two fleets, same seed, acceleration noise on (the dynamics draw from their generator):
    with and without the estimator error the truth is bit for bit the same; the reported
    LOCAL_POSITION_NED (float32) is the truth (none) or the truth plus the error (px4-sih) of
    the tick it left at (its time_boot_ms)."""
    vp = VehicleParams(accel_noise_std_mps2=0.3)
    runs = {}
    for name in ("none", "px4-sih"):
        c = Client(estimator=name, vehicle=vp, seed=11)
        try:
            c.fleet.step(1)
            assert c.command(400, 1) == 0
            assert c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 2.0) == 0
            c.run_for(6.0)
            c.recv()
            ticks = {}
            for _ in range(50):
                c.fleet.step(1)
                f = c.fleet
                err = f.estimator.pos_err_m[0].copy() if f.estimator is not None else np.zeros(3)
                ticks[round(f.now_s * 1000)] = (f.state[0, 0:3].copy(), err)
            c.pump()
            sent = [m for m in c.recv() if m.get_type() == "LOCAL_POSITION_NED"]
            runs[name] = (c.fleet.state.copy(), c.fleet.now_s, sent, ticks)
        finally:
            c.close()
    (s0, t0, sent0, ticks0), (s1, t1, sent1, ticks1) = runs["none"], runs["px4-sih"]
    assert t0 == t1 and np.array_equal(s0, s1)
    assert -s0[0, 2] == pytest.approx(2.0, abs=0.3)  # flying
    assert len(sent0) >= 4 and len(sent1) >= 4
    for m in sent0:
        truth, _ = ticks0[m.time_boot_ms]
        assert np.allclose([m.x, m.y, m.z], truth, atol=1e-5)  # float32
    offsets = []
    for m in sent1:
        truth, err = ticks1[m.time_boot_ms]
        assert np.allclose(np.array([m.x, m.y, m.z]) - truth, err, atol=1e-5)
        offsets.append(np.linalg.norm(err))
    assert min(offsets) > 0.005  # centimetres off the truth


def _listen(sock: socket.socket, seconds: float) -> list:
    sock.settimeout(0.1)
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    out = []
    t_end = time.monotonic() + seconds
    try:
        while time.monotonic() < t_end:
            try:
                data, _ = sock.recvfrom(65535)
            except TimeoutError:
                continue
            out += [m for m in rx.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
    finally:
        sock.close()
    return out


@pytest.mark.integration
@pytest.mark.xdist_group("flights")
def test_vehiclesim_with_the_option_reports_noisy_positions_over_udp():
    """``python -m vehiclesim --estimator px4-sih``: a vehicle standing still at its start
    reports a local position wandering by centimetres (and GLOBAL_POSITION_INT with it);
    without the option it reports exactly its start."""
    figures = {}
    for name in ("none", "px4-sih"):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        remote = sock.getsockname()[1]
        bind = free_udp_block(1)
        cmd = [sys.executable, "-m", "vehiclesim", "--count", "1", "--quiet",
               "--remote-port-base", str(remote), "--bind-port-base", str(bind),
               "--status-interval", "0", "--estimator", name, "--seed", "5"]  # fmt: skip
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout is not None and "vehiclesim ready" in _ready(proc)
            msgs = _listen(sock, 4.0)
        finally:
            proc.terminate()
            proc.wait(10)
        lpn = np.array(
            [(m.x, m.y, m.z) for m in msgs if m.get_type() == "LOCAL_POSITION_NED"], dtype=float
        )
        gpi = np.array(
            [(m.lat, m.lon) for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"], dtype=float
        )
        assert len(lpn) > 60 and len(gpi) > 100, (name, len(lpn), len(gpi))
        figures[name] = (lpn, gpi)
    lpn, gpi = figures["none"]
    assert np.all(lpn == 0.0)  # the truth: standing at its start, its local origin
    assert np.all(gpi == gpi[0])
    lpn, gpi = figures["px4-sih"]
    spread = lpn.max(axis=0) - lpn.min(axis=0)
    assert np.all(np.abs(lpn[:, :2]).max(axis=0) > 0.005), lpn[:3]  # off the truth by cm
    assert np.all(spread > 0.001) and np.all(np.abs(lpn).max(axis=0) < 1.5)
    assert len(np.unique(gpi[:, 0])) > 3  # the global fix moves with it (1e-7 deg = 1.1 cm)


def _ready(proc: subprocess.Popen) -> str:
    assert proc.stdout is not None
    for _ in range(20):
        line = proc.stdout.readline()
        if "vehiclesim ready" in line or not line:
            return line
    return ""


def test_estimator_tilt_flies_the_attitude_estimate():
    """With ``estimator_tilt`` the autopilot levels its attitude *estimate*: under a level
    OFFBOARD target the truth settles at minus the estimate's roll/pitch error (degrees, as PX4
    SIH's), the reported ATTITUDE is level; without it the truth is level."""
    out = {}
    for tilt in (False, True):
        c = Client(estimator="px4-sih", estimator_tilt=tilt, seed=2)
        try:
            c.fleet.step(1)
            c.attitude(0.5)
            c.step(1)
            assert c.command(176, 1, 6) == 0
            assert c.command(400, 1) == 0
            c.fly(1.5, 0.6)  # climb clear of the ground, level target
            c.recv()
            c.fly(0.5, 0.5)
            att = _last(c.recv(), "ATTITUDE")
            est = c.fleet.estimator
            assert est is not None
            out[tilt] = (c.fleet.state[0, 6:8].copy(), est.tilt_err_rad[0].copy(), att)
        finally:
            c.close()
    truth, _, att = out[False]
    assert np.allclose(truth, 0.0, atol=1e-3) and abs(att.roll) < 1e-3
    truth, err, att = out[True]
    assert np.degrees(np.abs(err)).max() > 1.0  # this seed: a tilt error of degrees
    # within 0.5 deg: the error moves (RMS ~0.3 deg) over the inner loop's lag (~0.1 s)
    assert np.allclose(truth, -err, atol=math.radians(0.5))
    assert np.allclose([att.roll, att.pitch], 0.0, atol=math.radians(0.5))


def _pair_correlation(x: np.ndarray) -> float:
    """The mean over vehicle pairs of the correlation of two vehicles' series (T, 3)."""
    c = np.corrcoef(x.T)
    return float(np.mean([c[0, 1], c[0, 2], c[1, 2]]))


def test_tilt_model_matches_the_recorded_attitude_error():
    """PX4 SIH's attitude estimate against its truth (tests/data/px4_sitl_tilt_error.npz, 3
    vehicles x 68 s holding by themselves), against 40 simulated fleets of 3: the model's RMS
    about each vehicle's mean within 20 % of the recording's per axis, the 1/e time within 40 %
    (the record holds 10-25 correlation times), the per-vehicle means' RMS within 40 % (6 means),
    and the correlation between two vehicles of a fleet within 0.25 of the recording's after
    12 s (roll 0.40, pitch 0.63; 0.70 / 0.42 in formup's flight, px4_sitl_tilt_formup.npz: the
    model's shared part, 0.45, is the middle of the four)."""
    d = np.load(DATA / "px4_sitl_tilt_error.npz")
    rec = np.radians(d["tilt_err_cdeg"].astype(float) / 100.0)  # (T, 3, 2)
    tilt = estimator.PX4_SIH.tilt
    assert tilt is not None
    fleets, steps = 40, 3000
    sim = np.empty((steps, fleets, 3, 2))
    for f in range(fleets):
        est = estimator.EstimatorError(3, estimator.PX4_SIH, np.random.default_rng(900 + f))
        for k in range(steps):
            est.step(DT_S)
            sim[k, f] = est.tilt_err_rad
    flat = sim.reshape(steps, fleets * 3, 2)
    after = d["t_s"] > 12.0
    for ax in range(2):
        r, s = rec[..., ax], flat[..., ax]
        rms_r = np.sqrt(np.mean((r - r.mean(0)) ** 2))
        rms_s = np.sqrt(np.mean((s - s.mean(0)) ** 2))
        assert rms_s == pytest.approx(rms_r, rel=0.2), (ax, rms_s, rms_r)
        assert _acf_1e_s(s) == pytest.approx(_acf_1e_s(r), rel=0.4), ax
        corr_r = _pair_correlation(r[after])
        corr_s = np.mean([_pair_correlation(sim[:, f, :, ax]) for f in range(fleets)])
        assert corr_s == pytest.approx(corr_r, abs=0.25), (ax, corr_s, corr_r)
    means_r = np.sqrt(np.mean(rec.mean(0) ** 2))
    means_s = np.sqrt(np.mean(flat.mean(0) ** 2))
    assert means_s == pytest.approx(means_r, rel=0.4), (means_s, means_r)


def test_the_trim_model_is_px4s_position_error_with_a_constant_tilt():
    """``px4-sih-trim``: PX4 SIH's position and velocity model, and each vehicle's tilt error a
    constant (no wander) drawn with PX4 SIH's RMS, 1.39 deg."""
    trim = estimator.MODELS["px4-sih-trim"]
    assert trim is not None and trim.tilt is not None and estimator.PX4_SIH.tilt is not None
    assert trim.axes == estimator.PX4_SIH.axes
    assert trim.tilt.bias_rad == estimator.PX4_SIH.tilt.bias_rad
    est = estimator.EstimatorError(400, trim, np.random.default_rng(5))
    first = est.tilt_err_rad.copy()
    for _ in range(500):
        est.step(DT_S)
    np.testing.assert_array_equal(est.tilt_err_rad, first)
    rms_deg = math.degrees(float(np.sqrt(np.mean(first**2))))
    assert rms_deg == pytest.approx(1.39, rel=0.1)


def test_an_unknown_estimator_in_a_config_file_is_one_line_naming_it(tmp_path):
    import argparse

    from coordinator.errors import ConfigError
    from vehiclesim import cli

    path = tmp_path / "sim.toml"
    path.write_text('estimator = "kalman"\nseed = 3\n')
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    with pytest.raises(ConfigError) as exc:
        cli.config_from_args(parser.parse_args(["--config", str(path)]))
    assert str(exc.value) == (
        f"{path}: estimator: 'kalman': expected one of none, px4-sih, px4-sih-trim, ardupilot-sitl"
    )
    cfg = cli.config_from_args(parser.parse_args(["--estimator", "px4-sih", "--seed", "4"]))
    assert (cfg.estimator, cfg.seed, cfg.estimator_tilt) == ("px4-sih", 4, False)
