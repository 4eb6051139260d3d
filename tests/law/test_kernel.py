"""The control kernel: its float and array evaluations agree, and it is the only copy of the law.

* Random rows (both laws, leaders and followers, some saturating every bound): the kernel on
  Python floats one row at a time (``ops.FLOATS``) and on ``(k,)`` columns (``ops.ARRAYS``) give
  the same outputs to 1e-12, and the quaternion is a unit one.
* One row per agent of a swarm, gathered as an agent does (neighbour sums, the leader's centroid
  sums), equals :class:`LawA`/:class:`LawB` plus :func:`outer.attitude_target` to 1e-9.
* The runtime, the offline runner and the link's state tracker define no saturation, clip or
  quaternion helper, do no arithmetic on a gain, call no tan/atan and inline no ``min(max())``
  saturation with a variable bound: the law's arithmetic lives in ``coordinator/law`` alone (an
  AST check).
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from coordinator.law import formation as F
from coordinator.law import kernel
from coordinator.law import topologies as G
from coordinator.law.gains import InnerLoop, LawAGains, LawBGains
from coordinator.law.kernel import AgentIn, LawSettings
from coordinator.law.law_a import LawA
from coordinator.law.law_b import LawB
from coordinator.law.ops import ARRAYS, FLOATS
from coordinator.law.outer import OuterGains, attitude_target
from coordinator.law.reference import RefSample

ROOT = Path(__file__).resolve().parents[2]
SETTINGS = {
    k: LawSettings(k, LawAGains(), LawBGains(), InnerLoop(), OuterGains(), 2.0) for k in "AB"
}


def _random_rows(rng: np.random.Generator, k: int) -> list[AgentIn]:
    rows = []
    for i in range(k):
        scale = 6.0 if i % 3 == 0 else 0.3
        lead = float(i % 5 == 0)
        vals = [
            *rng.normal(0, scale, 3), *rng.normal(0, scale, 3), *rng.normal(0, 0.2, 2),
            rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi, math.pi),
            *rng.normal(0, 2, 2), float(rng.integers(0, 4)), *rng.normal(0, 4, 4), lead,
            rng.uniform(0.1, 0.5) if lead else 1.0, *rng.normal(0, 3, 2), *rng.normal(0, 2, 6),
            *rng.normal(0, 1, 2),
        ]  # fmt: skip
        rows.append(AgentIn(*(float(v) for v in vals)))
    return rows


@pytest.mark.parametrize("kind", ["A", "B"])
def test_float_and_array_evaluations_agree(kind: str) -> None:
    rows = _random_rows(np.random.default_rng(7), 60)
    st = SETTINGS[kind]
    floats = np.array([kernel.cycle(FLOATS, st, r) for r in rows], dtype=float)
    arrays = np.array(kernel.run(st, rows), dtype=float)  # 60 >= VECTOR_MIN: one array call
    assert len(rows) >= kernel.VECTOR_MIN
    np.testing.assert_allclose(arrays, floats, rtol=0, atol=1e-12)
    cols = kernel.cycle(ARRAYS, st, AgentIn._make(np.array(rows).T))
    np.testing.assert_allclose(np.array(np.broadcast_arrays(*cols)).T, floats, atol=1e-12)
    q = floats[:, 10:14]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert (floats[:, 14] >= 0).all() and (floats[:, 14] <= st.outer.thrust_max_norm).all()
    # the leader inputs are zero on rows without lead, non-zero on the others
    lead = np.array([r.lead for r in rows]) > 0
    assert np.all(floats[~lead, 8:10] == 0.0) and np.abs(floats[lead, 8:10]).min() > 0


@pytest.mark.parametrize("kind", ["A", "B"])
def test_float_and_array_evaluations_agree_with_the_integral_action(kind: str) -> None:
    """``k_int > 0``, random cycle times and integral states (some at their clip, some rows
    saturated): the float and array evaluations give the same command and the same next state,
    which stays inside the clip."""
    rng = np.random.default_rng(11)
    a = LawAGains(k_int=0.3, int_max_rad=math.radians(3.0))
    b = LawBGains(k_int=0.4, int_max_rad=math.radians(5.0))
    st = LawSettings(kind, a, b, InnerLoop(), OuterGains(), 2.0)
    clip = a.int_max_rad if kind == "A" else 9.81 * math.tan(b.int_max_rad)
    rows = [
        r._replace(dt_s=float(rng.uniform(0, 0.05)), int_x=float(rng.uniform(-clip, clip)),
                   int_y=float(rng.uniform(-clip, clip)))
        for r in _random_rows(rng, 60)
    ]  # fmt: skip
    floats = np.array([kernel.cycle(FLOATS, st, r) for r in rows], dtype=float)
    arrays = np.array(kernel.run(st, rows), dtype=float)
    np.testing.assert_allclose(arrays, floats, rtol=0, atol=1e-12)
    nxt = floats[:, 15:17]
    assert np.abs(nxt).max() <= clip + 1e-12
    moved = np.abs(nxt - np.array([(r.int_x, r.int_y) for r in rows])) > 0
    assert 0 < moved.sum() < moved.size  # some rows integrate, the gated (saturated) ones hold


@pytest.mark.parametrize("kind", ["A", "B"])
def test_float_and_array_evaluations_agree_with_the_disturbance_observer(kind: str) -> None:
    """``k_obs > 0``, random cycle times (some 0: re-seeded) and observer states (some beyond
    their clip): the float and array evaluations give the same command and next state; the
    estimate is clipped, the re-seeded rows start at the measured position and velocity, and the
    attitude target differs from the observer-free one exactly where ``d^`` is non-zero. With
    ``k_obs = 0`` the law's outputs are those of the observer-free law and the observer's
    position and velocity follow the measured ones, ``d^`` kept."""
    rng = np.random.default_rng(13)
    a, b = LawAGains(k_obs=2.0), LawBGains(k_obs=2.0)
    st = LawSettings(kind, a, b, InnerLoop(), OuterGains(), 2.0)
    clip = 9.81 * math.tan(a.obs_max_rad)
    rows = []
    for i, r in enumerate(_random_rows(rng, 60)):
        dt = 0.0 if i % 4 == 0 else float(rng.uniform(0.005, 0.05))
        d = rng.uniform(-2 * clip, 2 * clip, 2) if i % 7 else np.zeros(2)
        rows.append(r._replace(
            dt_s=dt, obs_px=r.pn + float(rng.normal(0, 0.05)), obs_vx=float(rng.normal(0, 0.5)),
            obs_dx=float(d[0]), obs_py=r.pe + float(rng.normal(0, 0.05)),
            obs_vy=float(rng.normal(0, 0.5)), obs_dy=float(d[1]),
        ))  # fmt: skip
    floats = np.array([kernel.cycle(FLOATS, st, r) for r in rows], dtype=float)
    arrays = np.array(kernel.run(st, rows), dtype=float)
    np.testing.assert_allclose(arrays, floats, rtol=0, atol=1e-12)
    col = kernel.AgentOut._fields.index
    obs = slice(col("obs_px"), col("obs_dy") + 1)  # the observer's six states
    att = slice(col("q_w"), col("q_z") + 1)  # the attitude target
    d_next = floats[:, [col("obs_dx"), col("obs_dy")]]
    assert np.abs(d_next).max() <= clip + 1e-12
    assert np.sum(np.abs(d_next) == clip) > 5  # rows started beyond the clip end on it
    seeded = np.array([r.dt_s == 0.0 for r in rows])
    prev = np.array([(r.pn, r.vn, r.obs_dx, r.pe, r.ve, r.obs_dy) for r in rows])
    inside = np.abs(prev[:, [2, 5]]).max(axis=1) <= clip
    np.testing.assert_array_equal(floats[seeded & inside, obs], prev[seeded & inside])
    plain = LawSettings(kind, LawAGains(), LawBGains(), InnerLoop(), OuterGains(), 2.0)
    off = np.array([kernel.cycle(FLOATS, plain, r) for r in rows], dtype=float)
    law_terms = slice(0, col("q_w"))  # acc, xi, xi', e, u
    np.testing.assert_array_equal(floats[:, law_terms], off[:, law_terms])  # the law's own
    differs = np.abs(floats[:, att] - off[:, att]).max(axis=1) > 1e-9
    np.testing.assert_array_equal(differs, np.abs(d_next).max(axis=1) > 1e-9)
    np.testing.assert_array_equal(off[:, obs], prev)  # k_obs = 0: measured x, v; d^ kept


@pytest.mark.parametrize("kind", ["A", "B"])
def test_rows_gathered_as_agents_do_equal_the_swarm_law(kind: str) -> None:
    rng = np.random.default_rng(3)
    g = G.random_connected(7, rng, p_extra=0.3, directed=True)
    form = F.polygon(7, 3.0)
    st = SETTINGS[kind]
    law = LawA(g, form) if kind == "A" else LawB(g, form)
    x, v = rng.normal(0, 1.5, (7, 2)), rng.normal(0, 0.8, (7, 2))
    z, vz = rng.normal(2.0, 0.3, 7), rng.normal(0, 0.5, 7)
    euler = np.column_stack([rng.normal(0, 0.1, (7, 2)), rng.uniform(-3, 3, 7)])
    ref = RefSample(np.array([0.4, -1.0]), np.zeros(2), np.zeros(2))
    out = law(x, v, ref)
    s, w = law.slots_m, law.weights
    pub = x if kind == "A" else out.xi  # what each vehicle publishes that the others read
    xi_dot = out.xi_dot if kind == "B" else np.zeros((7, 2))
    rows = []
    for i in range(7):
        nb = list(g.neighbours[i])
        lead = i == g.leader
        others = [k for k in range(7) if k != i]
        par = law.parent[i] if kind == "B" else -1
        up = xi_dot[par] if (not lead and par >= 0) else np.zeros(2)
        c = kernel.leader_centroid(
            st, x[i, 0], x[i, 1], v[i, 0], v[i, 1], s[i, 0], s[i, 1], w[i], w[others].tolist(),
            pub[others].tolist(),
        ) if lead else (0.0, 0.0)  # fmt: skip
        row = AgentIn(
            x[i, 0], x[i, 1], -z[i], v[i, 0], v[i, 1], -vz[i], *euler[i], euler[i, 2],
            s[i, 0], s[i, 1], len(nb), *pub[nb].sum(0), *s[nb].sum(0), float(lead),
            w[i] if lead else 1.0, *c, *ref.pos_m, *ref.vel_mps, *ref.acc_mps2, *up,
        )  # fmt: skip
        rows.append(row)
    got = kernel.run(st, rows)
    tgt = attitude_target(
        out.acc_cmd_mps2, euler[:, 2], z, vz, 2.0, euler[:, 0], euler[:, 1], st.outer,
        yaw_d_rad=euler[:, 2],
    )  # fmt: skip
    np.testing.assert_allclose([(o.acc_x, o.acc_y) for o in got], out.acc_cmd_mps2, atol=1e-9)
    np.testing.assert_allclose([(o.q_w, o.q_x, o.q_y, o.q_z) for o in got], tgt.q_wxyz, atol=1e-9)
    np.testing.assert_allclose([o.thrust for o in got], tgt.thrust_norm, atol=1e-9)
    if kind == "B":
        np.testing.assert_allclose([(o.xi_dot_x, o.xi_dot_y) for o in got], xi_dot, atol=1e-9)


GAINS = {
    "k_pos", "k_vel", "m_pos", "m_vel", "k_cm", "m_cm", "kappa", "gamma", "k_angle", "k_rate",
    "k_z_vel", "k_z_pos", "m_z_vel", "m_z_pos", "tilt_max_rad", "thrust_max_norm",
}  # fmt: skip
TRIG = {"tan", "atan", "arctan", "arctan2", "atan2"}
OUTSIDE_LAW = [
    *sorted((ROOT / "coordinator" / "runtime").glob("*.py")),
    *sorted((ROOT / "coordinator" / "offline").glob("*.py")),
    ROOT / "coordinator" / "link" / "translate.py",
]


def _name(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return ""


@pytest.mark.parametrize("path", OUTSIDE_LAW, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_law_arithmetic_lives_only_in_coordinator_law(path: Path) -> None:
    tree = ast.parse(path.read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            low = node.name.lower()
            if any(w in low for w in ("sat", "clip", "euler_to", "to_quat", "quat_from")):
                found.append(f"defines {node.name}")
        elif isinstance(node, ast.BinOp):
            for side in (node.left, node.right):
                if isinstance(side, ast.Attribute) and side.attr in GAINS:
                    found.append(f"line {node.lineno}: arithmetic on the gain {side.attr}")
        elif isinstance(node, ast.Call):
            fn = _name(node.func)
            if fn in TRIG:
                found.append(f"line {node.lineno}: calls {fn}")
            inner = [
                a for a in node.args if isinstance(a, ast.Call) and _name(a.func) in ("min", "max")
            ]
            if fn in ("min", "max") and inner:
                # min(max(s, -b), b) with a variable bound b; a fraction clipped to constants
                # (a formation transition's min(1, max(0, f))) is not the law's
                args = [a for a in node.args if a is not inner[0]] + inner[0].args
                if sum(not isinstance(a, ast.Constant) for a in args) >= 2:
                    found.append(f"line {node.lineno}: an inline saturation min(max())")
    assert not found, f"{path.relative_to(ROOT)}: " + "; ".join(found)
