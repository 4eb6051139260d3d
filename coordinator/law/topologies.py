"""The named communication topologies and the builders of a :class:`~coordinator.law.graph.Graph`.

Agents are 0-based; a link ``(i, j)`` reads "i receives from j" (the conventions of
:mod:`coordinator.law.graph`). :data:`KINDS` names the topologies :func:`make` builds for
configurations: ``chain`` (undirected path, paper eq. 34), ``directed_cycle`` (the paper's cyclic
topology, i receives from i + 1), ``cycle`` (undirected ring), ``complete``, ``star`` /
``directed_star`` (centred on the leader) and ``custom`` (an edge list); :func:`random_connected`
draws a seeded graph in which the leader reaches every agent.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np

from coordinator.errors import GraphError
from coordinator.law.graph import Graph

KINDS = ("chain", "directed_cycle", "cycle", "complete", "star", "directed_star", "custom")


def _check_n(n: int, kind: str, minimum: int = 1) -> None:
    if not isinstance(n, int | np.integer) or n < minimum:
        raise GraphError(f"{kind} graph needs n >= {minimum} agents, got {n!r}")


def chain(n: int, leader: int = 0) -> Graph:
    """Undirected path ``0 - 1 - ... - n-1``: agent i receives from i-1 and i+1 (paper eq. 34)."""
    _check_n(n, "chain")
    rows = tuple(tuple(j for j in (i - 1, i + 1) if 0 <= j < n) for i in range(n))
    return Graph(n, rows, leader, "chain")


def directed_cycle(n: int, leader: int = 0) -> Graph:
    """The paper's cyclic topology: agent i receives from ``(i + 1) % n`` (1<-2, 2<-3, 3<-1)."""
    _check_n(n, "directed_cycle", 2)
    return Graph(n, tuple(((i + 1) % n,) for i in range(n)), leader, "directed_cycle")


def cycle(n: int, leader: int = 0) -> Graph:
    """Undirected ring: agent i receives from ``i - 1`` and ``i + 1`` (mod n)."""
    _check_n(n, "cycle", 2)
    rows = tuple(tuple(sorted({(i - 1) % n, (i + 1) % n})) for i in range(n))
    return Graph(n, rows, leader, "cycle")


def complete(n: int, leader: int = 0) -> Graph:
    """Everyone receives from everyone else (lambda2 = n)."""
    _check_n(n, "complete")
    return Graph(
        n, tuple(tuple(j for j in range(n) if j != i) for i in range(n)), leader, "complete"
    )


def star(n: int, leader: int = 0, directed: bool = False) -> Graph:
    """Star centred on the leader.

    Undirected (default): the leader hears every follower and each follower hears the leader
    (balanced: uniform centroid weights, lambda2 = 1). ``directed=True``: followers only listen to
    the leader, who listens to nobody (centroid weights ``e_leader``, lambda2 = 1).
    """
    _check_n(n, "star")
    if not 0 <= leader < n:
        raise GraphError(f"star graph: leader {leader} outside 0..{n - 1}")
    rows: list[tuple[int, ...]] = []
    for i in range(n):
        if i == leader:
            rows.append(() if directed else tuple(j for j in range(n) if j != leader))
        else:
            rows.append((leader,))
    return Graph(n, tuple(rows), leader, "directed_star" if directed else "star")


def from_edges(
    n: int,
    edges: Iterable[Sequence[int]],
    leader: int = 0,
    directed: bool = False,
    name: str = "custom",
) -> Graph:
    """Graph from links ``(i, j)`` = "i receives from j"; ``directed=False`` adds every reverse.

    Repeated links are merged; a self-link or an index outside ``0..n-1`` raises
    :class:`GraphError`.
    """
    _check_n(n, name)
    rows: list[set[int]] = [set() for _ in range(n)]
    for edge in edges:
        if len(edge) != 2:
            raise GraphError(f"graph {name!r}: edge {tuple(edge)!r} must be a pair (i, j)")
        i, j = int(edge[0]), int(edge[1])
        for k in (i, j):
            if not 0 <= k < n:
                raise GraphError(
                    f"graph {name!r}: edge ({i}, {j}) names agent {k} outside 0..{n - 1}"
                )
        if i == j:
            raise GraphError(f"graph {name!r}: self-link ({i}, {i})")
        rows[i].add(j)
        if not directed:
            rows[j].add(i)
    return Graph(n, tuple(tuple(sorted(r)) for r in rows), leader, name)


def random_connected(
    n: int,
    rng: np.random.Generator,
    p_extra: float = 0.2,
    leader: int = 0,
    directed: bool = False,
) -> Graph:
    """A random graph in which every agent is reached from the leader (seeded by ``rng``).

    A random spanning tree is grown from the leader (each new agent, in a random order, attaches to
    a uniformly chosen agent already in the tree and receives from it; undirected graphs add the
    reverse link), then every other ordered pair ``(i, j)`` (directed) or unordered pair
    (undirected) becomes a link with probability ``p_extra``.
    """
    _check_n(n, "random_connected")
    if not 0.0 <= p_extra <= 1.0:
        raise GraphError(f"random_connected: p_extra must be in [0, 1], got {p_extra!r}")
    if not 0 <= leader < n:
        raise GraphError(f"random_connected: leader {leader} outside 0..{n - 1}")
    links: set[tuple[int, int]] = set()
    others = [k for k in range(n) if k != leader]
    order = [others[k] for k in rng.permutation(len(others))]
    in_tree = [leader]
    for i in order:
        j = in_tree[int(rng.integers(len(in_tree)))]
        links.add((i, j))
        in_tree.append(i)
    for i in range(n):
        for j in range(n):
            if i == j or (not directed and j < i):
                continue
            present = (i, j) in links if directed else (i, j) in links or (j, i) in links
            if not present and rng.random() < p_extra:
                links.add((i, j))
    return from_edges(n, sorted(links), leader, directed, "random_connected")


def make(
    kind: str,
    n: int,
    leader: int = 0,
    edges: Iterable[Sequence[int]] | None = None,
    directed: bool = True,
) -> Graph:
    """Build a graph by name for configurations.

    ``kind`` is one of :data:`KINDS`; ``"custom"`` needs ``edges`` (pairs ``(i, j)``: i receives
    from j), taken as directed unless ``directed=False``. Raises :class:`GraphError` for an
    unknown kind or edges given to a named topology.
    """
    builders: Mapping[str, Callable[[int, int], Graph]] = {
        "chain": chain,
        "directed_cycle": directed_cycle,
        "cycle": cycle,
        "complete": complete,
        "star": star,
    }
    if kind == "custom":
        if edges is None:
            raise GraphError(
                "graph kind 'custom' needs an edge list [(i, j), ...]: i receives from j"
            )
        return from_edges(n, edges, leader, directed)
    if edges is not None:
        raise GraphError(f"graph kind {kind!r} takes no edge list (use kind 'custom')")
    if kind == "directed_star":
        return star(n, leader, directed=True)
    builder = builders.get(kind)
    if builder is None:
        raise GraphError(f"unknown graph kind {kind!r}; known: {', '.join(KINDS)}")
    return builder(n, leader)
