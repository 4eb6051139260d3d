"""Communication graphs: Laplacian, reachability, lambda2, centroid weights, the leader tree."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from coordinator.errors import GraphError
from coordinator.law import topologies as g
from coordinator.law.graph import Graph, UnreachedAgentsError


def named_graphs() -> list[Graph]:
    rng = np.random.default_rng(20240601)
    out = [
        g.chain(3),
        g.chain(7, leader=3),
        g.directed_cycle(3),
        g.directed_cycle(6, leader=2),
        g.cycle(5),
        g.complete(4),
        g.star(5),
        g.star(5, leader=2, directed=True),
    ]
    out += [g.random_connected(n, rng, 0.2) for n in (2, 5, 12)]
    out += [g.random_connected(n, rng, 0.15, leader=1, directed=True) for n in (3, 6, 15)]
    return out


DISCONNECTED = [
    # undirected, two components: {0, 1} and {2, 3}
    g.from_edges(4, [(0, 1), (2, 3)], directed=False, name="two_islands"),
    # directed: the leader 0 listens to 1 but nobody listens to 0
    g.from_edges(3, [(0, 1), (1, 2), (2, 1)], directed=True, name="deaf_leader"),
    # directed path 0 -> 1 -> 2 with the leader at the sink
    g.from_edges(3, [(1, 0), (2, 1)], leader=2, directed=True, name="leader_at_sink"),
    # isolated agent
    g.from_edges(3, [(0, 1), (1, 0)], directed=True, name="isolated"),
]


@pytest.mark.parametrize("graph", named_graphs(), ids=lambda gr: f"{gr.name}{gr.n}")
def test_laplacian_rows_sum_to_zero_and_degrees_on_the_diagonal(graph: Graph) -> None:
    lap = graph.laplacian()
    assert np.array_equal(lap.sum(axis=1), np.zeros(graph.n))
    assert np.array_equal(np.diag(lap), [len(r) for r in graph.neighbours])
    assert np.array_equal(lap, np.diag(graph.adjacency().sum(axis=1)) - graph.adjacency())
    for i, j in graph.edges():
        assert lap[i, j] == -1.0
        assert j in graph.neighbours[i]


def test_paper_directed_cycle_laplacian_is_eq_41() -> None:
    # (41)-(42): xi1' = (xi2 - xi1), xi2' = (xi3 - xi2), xi3' = (xi1 - xi3)  ->  -L
    expected = np.array([[-1, 1, 0], [0, -1, 1], [1, 0, -1]], dtype=float)
    assert np.array_equal(-g.directed_cycle(3).laplacian(), expected)
    assert g.directed_cycle(3).edges() == [(0, 1), (1, 2), (2, 0)]
    assert g.directed_cycle(3).is_directed()


def test_paper_chain_laplacian_is_eq_36() -> None:
    expected = np.array([[-1, 1, 0], [1, -2, 1], [0, 1, -1]], dtype=float)
    assert np.array_equal(-g.chain(3).laplacian(), expected)
    assert not g.chain(3).is_directed()


@pytest.mark.parametrize("graph", named_graphs(), ids=lambda gr: f"{gr.name}{gr.n}")
def test_lambda2_positive_when_every_agent_is_reached(graph: Graph) -> None:
    graph.validate()
    assert graph.unreached() == ()
    assert graph.lambda2() > 1e-6


@pytest.mark.parametrize("graph", DISCONNECTED, ids=lambda gr: gr.name)
def test_lambda2_zero_and_validate_names_unreached_agents(graph: Graph) -> None:
    assert graph.lambda2() == 0.0
    with pytest.raises(UnreachedAgentsError) as info:
        graph.validate()
    assert isinstance(info.value, GraphError)
    assert info.value.unreached == graph.unreached() != ()
    for k in info.value.unreached:
        assert str(k) in str(info.value)
    assert graph.name in str(info.value)


def test_unreached_lists_the_right_agents() -> None:
    assert DISCONNECTED[0].unreached() == (2, 3)
    assert DISCONNECTED[1].unreached() == (1, 2)
    assert DISCONNECTED[2].unreached() == (0, 1)
    assert DISCONNECTED[3].unreached() == (2,)


def test_lambda2_closed_forms() -> None:
    # complete graph: n; undirected cycle: 2 - 2 cos(2 pi / n); path: 2 - 2 cos(pi / n);
    # directed cycle: eigenvalues 1 - exp(2 pi i k / n), smallest real part 1 - cos(2 pi / n);
    # stars: 1.
    for n in (3, 5, 8):
        assert g.complete(n).lambda2() == pytest.approx(n, rel=1e-12)
        assert g.cycle(n).lambda2() == pytest.approx(2 - 2 * np.cos(2 * np.pi / n), rel=1e-12)
        assert g.chain(n).lambda2() == pytest.approx(2 - 2 * np.cos(np.pi / n), rel=1e-12)
        assert g.directed_cycle(n).lambda2() == pytest.approx(1 - np.cos(2 * np.pi / n), rel=1e-9)
        assert g.star(n).lambda2() == pytest.approx(1.0, rel=1e-12)
        assert g.star(n, directed=True).lambda2() == pytest.approx(1.0, rel=1e-12)


def test_reached_undirected_iff_connected_random() -> None:
    # lambda2 > 0 exactly when every agent is reached, over random (possibly disconnected) graphs
    rng = np.random.default_rng(7)
    seen = {True: 0, False: 0}
    for _ in range(200):
        n = int(rng.integers(2, 8))
        directed = bool(rng.integers(2))
        edges = [(i, j) for i in range(n) for j in range(n) if i != j and rng.random() < 0.25]
        graph = g.from_edges(n, edges, leader=int(rng.integers(n)), directed=directed)
        reached = graph.unreached() == ()
        seen[reached] += 1
        assert (graph.lambda2() > 1e-9) == reached, graph
        if not directed:  # independent of the reachability shortcut: multiplicity of eigenvalue 0
            second = np.sort(np.linalg.eigvalsh(graph.laplacian()))[1]
            assert (second > 1e-9) == reached
    assert seen[True] > 20 and seen[False] > 20


@pytest.mark.parametrize("n", [2, 3, 4, 7])
def test_directed_cycle_weights_uniform(n: int) -> None:
    w = g.directed_cycle(n).centroid_weights()
    assert np.array_equal(w, np.full(n, 1.0 / n))


@pytest.mark.parametrize("graph", named_graphs(), ids=lambda gr: f"{gr.name}{gr.n}")
def test_centroid_weights_are_a_normalised_left_null_vector(graph: Graph) -> None:
    w = graph.centroid_weights()
    assert np.all(w >= 0)
    assert w.sum() == pytest.approx(1.0, abs=1e-14)
    assert np.max(np.abs(w @ graph.laplacian())) < 1e-12
    assert w[graph.leader] > 0
    if not graph.is_directed():
        assert np.allclose(w, 1.0 / graph.n, atol=1e-15)


def test_directed_star_weights_are_e_leader() -> None:
    for leader in (0, 3):
        graph = g.star(5, leader=leader, directed=True)
        w = graph.centroid_weights()
        expected = np.zeros(5)
        expected[leader] = 1.0
        assert np.array_equal(w, expected)


def test_unbalanced_digraph_weights_closed_form() -> None:
    # 0 <-> 1, 2 <- 0, 2 <- 1: roots {0, 1}, L restricted = [[1, -1], [-1, 1]], w = (1/2, 1/2, 0)
    graph = g.from_edges(3, [(0, 1), (1, 0), (2, 0), (2, 1)], directed=True)
    assert np.allclose(graph.centroid_weights(), [0.5, 0.5, 0.0], atol=1e-15)
    # 0 <- 1, 1 <- 0, 1 <- 2, 2 <- 0: all roots, unbalanced; solve w^T L = 0 by hand:
    # L = [[1,-1,0],[-1,2,-1],[-1,0,1]] -> w0 = 2 w1, w2 = w1 -> w = (2, 1, 1)/4
    graph = g.from_edges(3, [(0, 1), (1, 0), (1, 2), (2, 0)], directed=True)
    assert not graph.is_balanced()
    assert np.allclose(graph.centroid_weights(), np.array([2, 1, 1]) / 4, atol=1e-14)


def test_weighted_centroid_moves_only_with_the_leader_input() -> None:
    # x' = -L x + e_leader u: d/dt (w^T x) = w_leader u. Explicit Euler keeps w^T x exact.
    graph = g.from_edges(4, [(0, 1), (1, 0), (1, 2), (2, 0), (3, 2)], directed=True)
    w = graph.centroid_weights()
    lap = graph.laplacian()
    x = np.array([1.0, -2.0, 0.5, 4.0])
    b = np.zeros(4)
    b[graph.leader] = 1.0
    dt, u = 1e-3, 0.7
    c0 = w @ x
    for _ in range(2000):
        x = x + dt * (-lap @ x + b * u)
    assert w @ x == pytest.approx(c0 + w[graph.leader] * u * 2.0, abs=1e-10)


def test_centroid_weights_refuse_when_leader_has_zero_weight() -> None:
    # the leader 2 listens to 0, nobody listens to 2: roots = {0, 1}
    graph = g.from_edges(3, [(0, 1), (1, 0), (2, 0)], leader=2, directed=True, name="mute")
    with pytest.raises(GraphError, match=r"leader 2 has centroid weight 0"):
        graph.centroid_weights()
    # two components: no unique weights
    with pytest.raises(GraphError, match="not unique"):
        DISCONNECTED[0].centroid_weights()


def check_tree(graph: Graph) -> None:
    parent = graph.parent_tree()
    assert parent[graph.leader] == -1
    assert sum(1 for p in parent if p == -1) == 1
    depth = graph.tree_depths()
    for i, p in enumerate(parent):
        if i == graph.leader:
            continue
        assert p in graph.neighbours[i]  # the follower really receives from its parent
        assert depth[i] == depth[p] + 1
    # BFS: the depth is the shortest hop count from the leader along information links
    dist = {graph.leader: 0}
    frontier = [graph.leader]
    while frontier:
        nxt = []
        for j in frontier:
            for i in range(graph.n):
                if j in graph.neighbours[i] and i not in dist:
                    dist[i] = dist[j] + 1
                    nxt.append(i)
        frontier = nxt
    assert depth == tuple(dist[k] for k in range(graph.n))
    order = graph.tree_order()
    assert sorted(order) == list(range(graph.n)) and order[0] == graph.leader
    pos = {k: idx for idx, k in enumerate(order)}
    assert all(pos[p] < pos[i] for i, p in enumerate(parent) if p >= 0)


@pytest.mark.parametrize("graph", named_graphs(), ids=lambda gr: f"{gr.name}{gr.n}")
def test_parent_tree_properties(graph: Graph) -> None:
    check_tree(graph)


def test_parent_tree_of_the_paper_topologies() -> None:
    # chain (34)-(35): xi2 gets xi1', xi3 gets xi2'; cycle (41): xi3 gets xi1', xi2 gets xi3'
    assert g.chain(3).parent_tree() == (-1, 0, 1)
    assert g.directed_cycle(3).parent_tree() == (-1, 2, 0)
    assert g.directed_cycle(3).tree_order() == (0, 2, 1)


def test_parent_tree_refuses_unreached() -> None:
    with pytest.raises(UnreachedAgentsError, match=r"agent\(s\) 2, 3"):
        DISCONNECTED[0].parent_tree()


def test_random_connected_is_seeded_and_reached() -> None:
    a = g.random_connected(10, np.random.default_rng(3), 0.3)
    b = g.random_connected(10, np.random.default_rng(3), 0.3)
    c = g.random_connected(10, np.random.default_rng(4), 0.3)
    assert a == b
    assert a != c
    assert not a.is_directed()
    tree_only = g.random_connected(10, np.random.default_rng(5), 0.0)
    assert len(tree_only.edges()) == 2 * 9  # a spanning tree, both directions
    d = g.random_connected(10, np.random.default_rng(6), 0.0, leader=4, directed=True)
    assert len(d.edges()) == 9 and d.unreached() == ()
    for seed in range(30):
        rng = np.random.default_rng(seed)
        graph = g.random_connected(8, rng, 0.1, leader=seed % 8, directed=seed % 2 == 1)
        graph.validate()
        check_tree(graph)


def test_constructor_rejects_bad_structure() -> None:
    with pytest.raises(GraphError, match="outside"):
        Graph(2, ((1,), (2,)))
    with pytest.raises(GraphError, match="itself"):
        Graph(2, ((0,), ()))
    with pytest.raises(GraphError, match="twice"):
        Graph(3, ((1, 1), (), ()))
    with pytest.raises(GraphError, match="leader"):
        Graph(2, ((1,), (0,)), leader=5)
    with pytest.raises(GraphError, match="self-link"):
        g.from_edges(3, [(1, 1)])
    assert Graph(3, ([2, 1], [0], [0])).neighbours == ((1, 2), (0,), (0,))


def test_make_for_configs() -> None:
    assert g.make("directed_cycle", 3) == g.directed_cycle(3)
    assert g.make("chain", 4, leader=1) == g.chain(4, leader=1)
    assert g.make("directed_star", 4).centroid_weights()[0] == 1.0
    custom = g.make("custom", 3, edges=[(0, 1), (1, 2), (2, 0)])
    assert custom.laplacian().tolist() == g.directed_cycle(3).laplacian().tolist()
    undirected = g.make("custom", 3, edges=[(0, 1), (1, 2)], directed=False)
    assert undirected.neighbours == g.chain(3).neighbours
    with pytest.raises(GraphError, match="unknown graph kind 'ring'"):
        g.make("ring", 3)
    with pytest.raises(GraphError, match="needs an edge list"):
        g.make("custom", 3)
    with pytest.raises(GraphError, match="takes no edge list"):
        g.make("chain", 3, edges=[(0, 1)])


def test_law_primitives_load_only_numpy_and_the_standard_library() -> None:
    code = (
        "import sys\n"
        "import coordinator.law.graph, coordinator.law.topologies, coordinator.law.formation\n"
        "import coordinator.law.reference\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in "
        "('asyncio', 'pymavlink', 'zenoh', 'textual', 'vehiclesim')\n"
        "       or m.startswith(('coordinator.link', 'coordinator.bus', 'coordinator.runtime',"
        " 'coordinator.offline', 'coordinator.cli'))]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    assert out.stdout.strip() == ""


@pytest.mark.parametrize("seed", range(40))
def test_roots_by_one_backward_search_equal_the_brute_force(seed: int) -> None:
    """The fast path of ``roots`` (leader reaches all: the agents that reach the leader) and the
    per-agent search agree on random digraphs, including ones where the leader reaches few."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 12))
    edges = [(i, j) for i in range(n) for j in range(n) if i != j and rng.random() < 0.25]
    gr = Graph(n, tuple(tuple(j for i2, j in edges if i2 == i) for i in range(n)),
               int(rng.integers(0, n)), "random")  # fmt: skip
    brute = tuple(k for k in range(n) if len(gr.reached_from(k)) == n)
    assert gr.roots() == brute
