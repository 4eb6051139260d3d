"""Formations: the paper's triangle, shapes, transforms and the consistency of edge offsets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.errors import FormationError
from coordinator.law import formation as fm
from coordinator.law import topologies as g
from coordinator.law.formation import Formation, InconsistentOffsetsError

C30 = math.cos(math.pi / 6)
S30 = math.sin(math.pi / 6)


def printed_paper_offsets(r: float) -> dict[tuple[int, int], tuple[float, float]]:
    """Eqs. (18)-(20) as printed, 0-based: (18) x1-x2, (19) x3-x1, (20) x2-x3."""
    return {
        (0, 1): (r * C30, r * S30),
        (2, 0): (-r * C30, -r * S30),
        (1, 2): (r * math.cos(math.pi / 2), 2 * r * S30),
    }


def corrected_paper_offsets(r: float) -> dict[tuple[int, int], tuple[float, float]]:
    offsets = printed_paper_offsets(r)
    offsets[(0, 1)] = (r * C30, -r * S30)  # (18) with the sign of y1 - y2 corrected
    return offsets


@pytest.mark.parametrize("side_m", [1.0, 2.0, 3.7])
def test_paper_triangle_geometry(side_m: float) -> None:
    f = fm.paper_triangle(side_m)
    s = f.slots_m
    assert f.n == 3
    assert np.allclose(s.mean(axis=0), 0.0, atol=1e-15)
    # vehicle 0 ahead, 1 at +y, 2 at -y, equilateral of side r
    assert s[0, 0] > 0 and s[1, 0] < 0 and s[2, 0] < 0
    assert s[1, 1] == pytest.approx(side_m / 2) and s[2, 1] == pytest.approx(-side_m / 2)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        assert np.hypot(*f.offset(i, j)) == pytest.approx(side_m, rel=1e-14)
    # (19) and (20) as printed, (18) corrected
    assert np.allclose(f.offset(2, 0), [-side_m * C30, -side_m * S30], atol=1e-14)
    assert np.allclose(f.offset(1, 2), [0.0, side_m], atol=1e-14)
    assert np.allclose(f.offset(0, 1), [side_m * C30, -side_m * S30], atol=1e-14)


def test_paper_triangle_orders_vehicles_like_the_initial_conditions() -> None:
    # initial conditions: vehicle 1 at (0, 0.1), 2 at (-2, 0.5), 3 at (-2, -0.5): 1 ahead,
    # 2 on +y, 3 on -y, 2 and 3 level in x; the slots have the same ordering.
    init = np.array([[0.0, 0.1], [-2.0, 0.5], [-2.0, -0.5]])
    s = fm.paper_triangle(1.0).slots_m
    assert np.array_equal(np.sign(s - s.mean(0))[:, 0], np.sign(init - init.mean(0))[:, 0])
    assert np.array_equal(np.argsort(s[:, 1]), np.argsort(init[:, 1]))
    assert s[1, 0] == s[2, 0]


def test_printed_eq18_is_rejected_with_a_clear_message() -> None:
    r = 2.0
    with pytest.raises(InconsistentOffsetsError) as info:
        fm.from_edge_offsets(3, printed_paper_offsets(r))
    err = info.value
    assert isinstance(err, FormationError)
    assert err.residual_m > 0.1
    assert set(err.edges) == {(0, 1), (1, 2), (2, 0)}
    assert len(err.cycles) == 1
    cycle, closure = err.cycles[0]
    assert set(cycle) == {0, 1, 2} and cycle[0] == cycle[-1] and len(cycle) == 4
    # the y offsets sum to r around the cycle (either orientation), the x offsets to 0
    assert closure[0] == 0.0
    assert abs(closure[1]) == pytest.approx(r, rel=1e-12)
    text = str(err)
    assert "does not close by" in text and "(0, 1)" in text and "residual" in text


@pytest.mark.parametrize("r", [0.5, 2.0, 10.0])
def test_corrected_paper_offsets_give_paper_triangle(r: float) -> None:
    f = fm.from_edge_offsets(3, corrected_paper_offsets(r))
    assert np.max(np.abs(f.slots_m - fm.paper_triangle(r).slots_m)) < 1e-12


def test_chain_offsets_21_22_scaled_are_the_same_triangle() -> None:
    # chain topology (21)-(22) with r = 1 and (21) sign-corrected like (18): only two edges, no
    # cycle, so any offsets are consistent; these reproduce the triangle of side 1.
    f = fm.from_edge_offsets(3, {(0, 1): (C30, -S30), (1, 2): (0.0, 2 * S30)})
    assert np.max(np.abs(f.slots_m - fm.paper_triangle(1.0).slots_m)) < 1e-12


def test_inconsistency_names_each_open_cycle_in_a_larger_graph() -> None:
    target = fm.grid(6, 2.0, cols=3)
    offsets = {e: tuple(target.offset(*e)) for e in g.complete(6).edges() if e[0] < e[1]}
    assert np.max(np.abs(fm.from_edge_offsets(6, offsets).slots_m - target.slots_m)) < 1e-12
    bad = dict(offsets)
    bad[(3, 5)] = (bad[(3, 5)][0] + 0.3, bad[(3, 5)][1])
    with pytest.raises(InconsistentOffsetsError) as info:
        fm.from_edge_offsets(6, bad)
    assert (3, 5) in info.value.edges
    assert all(abs(abs(d[0]) - 0.3) < 1e-12 and abs(d[1]) < 1e-12 for _, d in info.value.cycles)
    # a perturbation below the tolerance is accepted
    tiny = dict(offsets)
    tiny[(3, 5)] = (tiny[(3, 5)][0] + 1e-12, tiny[(3, 5)][1])
    fm.from_edge_offsets(6, tiny)


def test_edge_offsets_reject_structure_errors() -> None:
    with pytest.raises(FormationError, match=r"agent\(s\) 2"):
        fm.from_edge_offsets(3, {(0, 1): (1.0, 0.0)})
    with pytest.raises(FormationError, match="outside"):
        fm.from_edge_offsets(2, {(0, 2): (1.0, 0.0)})
    with pytest.raises(FormationError, match="itself"):
        fm.from_edge_offsets(2, {(1, 1): (0.0, 0.0)})
    with pytest.raises(FormationError, match="finite"):
        fm.from_edge_offsets(2, {(0, 1): (math.nan, 0.0)})
    # a reverse edge that agrees is consistent; one that disagrees is not
    fm.from_edge_offsets(2, {(0, 1): (1.0, 2.0), (1, 0): (-1.0, -2.0)})
    with pytest.raises(InconsistentOffsetsError):
        fm.from_edge_offsets(2, {(0, 1): (1.0, 2.0), (1, 0): (1.0, 2.0)})


def test_shapes_coincide_where_they_should() -> None:
    r = 1.6
    tri = fm.paper_triangle(r).slots_m
    assert np.max(np.abs(fm.v_shape(3, r, math.pi / 3).slots_m - tri)) < 1e-14
    assert np.max(np.abs(fm.polygon(3, r / math.sqrt(3)).slots_m - tri)) < 1e-14
    assert np.max(np.abs(fm.make("triangle", 3, r).slots_m - tri)) < 1e-15
    assert fm.make("paper_triangle", 3, r) == fm.paper_triangle(r)
    assert fm.make("v_shape", 5, r) == fm.make("v", 5, r) == fm.v_shape(5, r, math.pi / 3)
    assert fm.make("grid", 4, r, rotation_rad=0.5) == fm.grid(4, r).rotated(0.5)


@pytest.mark.parametrize(
    "f",
    [
        fm.line(5, 1.5),
        fm.v_shape(7, 2.0, math.radians(100)),
        fm.polygon(6, 3.0),
        fm.grid(7, 2.5),
        fm.grid(12, 1.0, cols=4),
        fm.make("circle", 5, 2.0, rotation_rad=0.4),
    ],
    ids=["line", "v", "polygon", "grid", "grid4", "circle_rot"],
)
def test_shapes_are_centred_and_separated(f: Formation) -> None:
    assert np.allclose(f.slots_m.mean(axis=0), 0.0, atol=1e-14)
    assert f.min_separation_m() > 0.9


def test_shape_details() -> None:
    ln = fm.line(4, 2.0).slots_m
    assert np.allclose(np.diff(ln[:, 0]), -2.0) and np.allclose(ln[:, 1], 0.0)
    p = fm.polygon(8, 3.0)
    assert np.allclose(np.hypot(*p.slots_m.T), 3.0)
    assert p.min_separation_m() == pytest.approx(2 * 3.0 * math.sin(math.pi / 8))
    assert p.slots_m[2, 1] == pytest.approx(3.0)  # vehicle 2 at heading pi/2: +y (east)
    v = fm.v_shape(5, 1.0, math.pi / 2)
    # vehicles 1 and 3 on the +y arm at 45 degrees behind the apex (vehicle 0)
    for k, rank in ((1, 1), (3, 2)):
        d = v.offset(k, 0)
        assert d == pytest.approx([-rank * math.cos(math.pi / 4), rank * math.sin(math.pi / 4)])
    assert v.offset(4, 0)[1] < 0
    gr = fm.grid(6, 1.0, cols=3)
    assert gr.offset(4, 1) == pytest.approx([-1.0, 0.0])  # one row behind
    assert gr.offset(2, 0) == pytest.approx([0.0, 2.0])  # two columns across
    assert fm.polygon(1, 1.0).slots_m.tolist() == [[0.0, 0.0]]


def test_rotation_scale_and_centring() -> None:
    f = fm.paper_triangle(2.0)
    rot = f.rotated(math.pi / 2)
    # yaw sense: the front vehicle moves from +x (north) to +y (east)
    assert rot.slots_m[0] == pytest.approx([0.0, f.slots_m[0, 0]], abs=1e-15)
    assert np.allclose(f.rotated(0.3).rotated(-0.3).slots_m, f.slots_m, atol=1e-15)
    for i, j in ((0, 1), (1, 2)):
        assert np.hypot(*rot.offset(i, j)) == pytest.approx(np.hypot(*f.offset(i, j)))
    assert np.allclose(f.scaled(2.5).slots_m, fm.paper_triangle(5.0).slots_m, atol=1e-15)
    w = np.array([0.6, 0.4, 0.0])
    c = f.centred(w)
    assert np.allclose(w @ c.slots_m, 0.0, atol=1e-15)
    assert np.allclose(c.offset(0, 2), f.offset(0, 2))
    pos = f.positions_m([10.0, -3.0], w)
    assert np.allclose(w @ pos, [10.0, -3.0])
    with pytest.raises(FormationError, match="weights"):
        f.centred([1.0, -0.5, 0.5])


def test_laplacian_offsets_are_the_sum_over_neighbours() -> None:
    f = fm.polygon(5, 2.0)
    graph = g.random_connected(5, np.random.default_rng(11), 0.4, directed=True)
    lo = f.laplacian_offsets(graph.laplacian())
    for i in range(5):
        expected = sum((f.offset(i, j) for j in graph.neighbours[i]), np.zeros(2))
        assert np.allclose(lo[i], expected, atol=1e-14)
    assert set(f.edge_offsets(graph.edges())) == set(graph.edges())
    with pytest.raises(FormationError):
        f.laplacian_offsets(np.eye(3))


def test_formation_validation_and_immutability() -> None:
    with pytest.raises(FormationError, match="shape"):
        Formation(np.zeros((3, 3)))
    with pytest.raises(FormationError, match="finite"):
        Formation(np.array([[0.0, math.inf]]))
    src = np.array([[1.0, 0.0], [-1.0, 0.0]])
    f = Formation(src)
    src[0, 0] = 99.0
    assert f.slots_m[0, 0] == 1.0
    with pytest.raises(ValueError):
        f.slots_m[0, 0] = 5.0
    with pytest.raises(FormationError, match="unknown formation shape 'blob'"):
        fm.make("blob", 3, 1.0)
    with pytest.raises(FormationError, match="3 agents"):
        fm.make("triangle", 4, 1.0)
    with pytest.raises(FormationError, match="positive"):
        fm.line(3, -1.0)
