"""Communication graphs: who hears whom, the Laplacian, reachability, centroid weights, leader tree.

The named topologies and the builders are :mod:`coordinator.law.topologies`.

Conventions
-----------
Agents are numbered ``0 .. n-1`` (0-based everywhere in the code and in error messages).
``neighbours[i]`` lists the IN-neighbours of agent ``i``: agent ``i`` receives the state of every
``j in neighbours[i]`` (the paper's ``N_i``, "the set of vehicles transmitting their information to
the vehicle i"). Information therefore flows along ``j -> i``. An edge is written ``(i, j)``:
"i receives from j". A graph is undirected when ``j in N_i <=> i in N_j``.

The Laplacian (unit weights)::

    L[i, i] = |N_i|,   L[i, j] = -1 for j in N_i,   0 otherwise      (rows sum to 0: L 1 = 0)

so that the consensus protocol ``x_i' = -sum_{j in N_i} (x_i - x_j)`` is ``x' = -L x`` (eq. 13).

Reachability and lambda2
------------------------
Agent ``k`` is *reached* from the leader when a directed path ``leader -> ... -> k`` of
information links exists. When every agent is reached, 0 is a simple eigenvalue of ``L`` and, by
Gershgorin (every eigenvalue lies in a disc centred at ``|N_i|`` with radius ``|N_i|``), every other
eigenvalue has a strictly positive real part. :meth:`Graph.lambda2` returns the smallest such real
part (the slowest consensus mode, ``exp(-lambda2 t)``), or 0 when some agent is not reached.

Centroid weights
----------------
With the leader's input ``x' = -L x + b u`` (eq. 25, ``b = e_leader``), a row vector ``w`` with
``w^T L = 0`` and ``sum(w) = 1`` gives ``d/dt (w^T x) = w_leader u``: the *weighted* centroid
``w^T x`` is the one quantity the leader moves while the consensus modes decay. For a balanced graph
(column sums of ``L`` zero, e.g. any undirected graph or the paper's directed cycle) ``w = 1/N`` and
``w^T x`` is the paper's ``x_CM`` (hence ``u = N k sigma(...)`` in eq. 26). For an unbalanced
digraph ``w`` is the normalised left null vector of ``L``; it is supported on the agents that reach
every other agent. When the leader's weight is 0 the leader cannot move the weighted centroid at
all, and :meth:`Graph.centroid_weights` refuses.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coordinator.errors import GraphError

FloatArray = NDArray[np.float64]


class UnreachedAgentsError(GraphError):
    """Some agents are not reached from the leader; ``unreached`` lists them (0-based)."""

    def __init__(self, graph_name: str, leader: int, unreached: tuple[int, ...]) -> None:
        self.graph_name = graph_name
        self.leader = leader
        self.unreached = unreached
        names = ", ".join(str(k) for k in unreached)
        super().__init__(
            f"graph {graph_name!r}: agent(s) {names} (0-based) not reached from leader {leader}: "
            "no chain of 'i receives from j' links carries the leader's information to them"
        )


@dataclass(frozen=True)
class Graph:
    """A communication graph over ``n`` agents with a designated leader.

    ``neighbours[i]`` are the 0-based IN-neighbours of ``i`` (``i`` receives from each of them).
    The constructor normalises each neighbour list to a sorted tuple of ints and rejects
    out-of-range indices, self-loops and duplicates with :class:`GraphError`. Reachability from the
    leader is not required here; :meth:`validate` checks it.
    """

    n: int
    neighbours: tuple[tuple[int, ...], ...]
    leader: int = 0
    name: str = "custom"

    def __post_init__(self) -> None:
        if not isinstance(self.n, int | np.integer) or self.n < 1:
            raise GraphError(f"graph {self.name!r}: n must be a positive integer, got {self.n!r}")
        n = int(self.n)
        object.__setattr__(self, "n", n)
        if len(self.neighbours) != n:
            raise GraphError(
                f"graph {self.name!r}: {len(self.neighbours)} neighbour lists for n = {n} agents"
            )
        normalised: list[tuple[int, ...]] = []
        for i, row in enumerate(self.neighbours):
            ints = [int(j) for j in row]
            for j in ints:
                if not 0 <= j < n:
                    raise GraphError(
                        f"graph {self.name!r}: agent {i} lists neighbour {j}, outside 0..{n - 1}"
                    )
                if j == i:
                    raise GraphError(f"graph {self.name!r}: agent {i} lists itself as neighbour")
            if len(set(ints)) != len(ints):
                raise GraphError(f"graph {self.name!r}: agent {i} lists a neighbour twice: {ints}")
            normalised.append(tuple(sorted(ints)))
        object.__setattr__(self, "neighbours", tuple(normalised))
        if not 0 <= int(self.leader) < n:
            raise GraphError(f"graph {self.name!r}: leader {self.leader} outside 0..{n - 1}")
        object.__setattr__(self, "leader", int(self.leader))

    # ------------------------------------------------------------------ structure
    def laplacian(self) -> FloatArray:
        """``L[i,i] = |N_i|``, ``L[i,j] = -1`` for ``j in N_i`` (``n x n``, rows sum to 0)."""
        lap = np.zeros((self.n, self.n))
        for i, row in enumerate(self.neighbours):
            lap[i, i] = len(row)
            for j in row:
                lap[i, j] = -1.0
        return lap

    def adjacency(self) -> FloatArray:
        """``A[i, j] = 1`` when ``i`` receives from ``j`` (so ``L = diag(A 1) - A``)."""
        adj = np.zeros((self.n, self.n))
        for i, row in enumerate(self.neighbours):
            for j in row:
                adj[i, j] = 1.0
        return adj

    def edges(self) -> list[tuple[int, int]]:
        """Every link ``(i, j)``: ``i`` receives from ``j``; sorted by ``i`` then ``j``."""
        return [(i, j) for i, row in enumerate(self.neighbours) for j in row]

    def is_directed(self) -> bool:
        """True unless every link ``(i, j)`` has its reverse ``(j, i)``."""
        links = set(self.edges())
        return any((j, i) not in links for (i, j) in links)

    def is_balanced(self) -> bool:
        """True when in-degree equals out-degree at every agent (column sums of ``L`` are 0)."""
        out_degree = [0] * self.n
        for _, j in self.edges():
            out_degree[j] += 1
        return all(len(self.neighbours[i]) == out_degree[i] for i in range(self.n))

    def listeners(self) -> tuple[tuple[int, ...], ...]:
        """OUT-neighbours: ``listeners()[j]`` are the agents that receive from ``j``."""
        out: list[list[int]] = [[] for _ in range(self.n)]
        for i, j in self.edges():
            out[j].append(i)
        return tuple(tuple(sorted(row)) for row in out)

    # ------------------------------------------------------------------ reachability
    def reached_from(
        self, source: int, out: Sequence[Sequence[int]] | None = None
    ) -> frozenset[int]:
        """Agents reached from ``source`` along information links ``j -> i`` (source included);
        ``out`` is :meth:`listeners` when the caller has it already (else built here)."""
        out = self.listeners() if out is None else out
        seen = {source}
        queue = deque([source])
        while queue:
            j = queue.popleft()
            for i in out[j]:
                if i not in seen:
                    seen.add(i)
                    queue.append(i)
        return frozenset(seen)

    def unreached(self) -> tuple[int, ...]:
        """Agents (sorted) that the leader's information never reaches."""
        seen = self.reached_from(self.leader)
        return tuple(k for k in range(self.n) if k not in seen)

    def validate(self) -> None:
        """Raise :class:`UnreachedAgentsError` (a :class:`GraphError`) naming unreached agents."""
        missing = self.unreached()
        if missing:
            raise UnreachedAgentsError(self.name, self.leader, missing)

    def roots(self) -> tuple[int, ...]:
        """Agents whose information reaches every agent (the support of the centroid weights).

        When the leader reaches every agent, k reaches every agent iff k reaches the leader, so
        the roots are one backward search from the leader over "i receives from j" (O(n + m));
        otherwise one forward search per agent (O(n (n + m)))."""
        out = self.listeners()
        if len(self.reached_from(self.leader, out)) == self.n:
            # backward: from i to the agents it receives from (neighbours[i])
            seen = {self.leader}
            queue = deque([self.leader])
            while queue:
                i = queue.popleft()
                for j in self.neighbours[i]:
                    if j not in seen:
                        seen.add(j)
                        queue.append(j)
            return tuple(sorted(seen))
        return tuple(k for k in range(self.n) if len(self.reached_from(k, out)) == self.n)

    # ------------------------------------------------------------------ spectra
    def lambda2(self) -> float:
        """Algebraic connectivity (1/s for unit-weight consensus).

        Undirected: the second smallest eigenvalue of the symmetric ``L``. Directed: the smallest
        real part among the eigenvalues other than the (simple) zero one. Returns 0.0 when some
        agent is not reached from the leader, and 0.0 for ``n = 1`` (no consensus mode).
        Every agent reached  <=>  ``lambda2() > 0``  (for ``n >= 2``).
        """
        if self.n == 1 or self.unreached():
            return 0.0
        lap = self.laplacian()
        if not self.is_directed():
            vals = np.linalg.eigvalsh(lap)
            return float(max(vals[1], 0.0))
        eig = np.linalg.eigvals(lap)
        order = np.argsort(np.abs(eig))
        rest = eig[order[1:]]  # drop the one zero eigenvalue (smallest modulus)
        return float(max(np.min(rest.real), 0.0))

    def centroid_weights(self) -> FloatArray:
        """Weights ``w >= 0``, ``sum(w) = 1``, ``w^T L = 0`` of the centroid the leader drives.

        Balanced graphs reached from the leader give exactly ``w = 1/n``. Otherwise ``w`` is the
        normalised left null vector of ``L``, zero outside :meth:`roots` and positive on it (on the
        roots ``L`` restricted is the Laplacian of a strongly connected digraph: Perron-Frobenius).
        Raises :class:`GraphError` when no agent reaches all others (``w`` is not unique) or when
        the leader's weight is 0 (it is not a root: ``d/dt w^T x = w_leader u = 0``).
        """
        roots = self.roots()
        if not roots:
            missing = self.unreached()
            raise GraphError(
                f"graph {self.name!r}: no agent reaches every other agent, so the centroid weights "
                f"are not unique (leader {self.leader} does not reach agents "
                f"{', '.join(map(str, missing))}, 0-based)"
            )
        if self.leader not in roots:
            missing = self.unreached()
            raise GraphError(
                f"graph {self.name!r}: the leader {self.leader} has centroid weight 0, so it "
                f"cannot move the weighted centroid (w^T L = 0 is supported on agents "
                f"{', '.join(map(str, roots))}; the leader does not reach agents "
                f"{', '.join(map(str, missing))}, 0-based)"
            )
        if len(roots) == self.n and self.is_balanced():
            return np.full(self.n, 1.0 / self.n)
        idx = np.asarray(roots)
        sub = self.laplacian()[np.ix_(idx, idx)]
        # Left null vector of sub: the left singular vector of the smallest singular value.
        u, _, _ = np.linalg.svd(sub)
        v = np.abs(u[:, -1])
        w = np.zeros(self.n)
        w[idx] = v / v.sum()
        return w

    # ------------------------------------------------------------------ leader tree
    def parent_tree(self) -> tuple[int, ...]:
        """Breadth-first tree from the leader over "i receives from j" links.

        ``parent[leader] = -1`` and, for every follower, ``parent[i] in neighbours[i]`` at the
        smallest hop count from the leader (ties: the agent discovered first, scanning in index
        order). The xi law (eqs. 32-33) feeds ``xi_dot[parent[i]]`` to agent ``i``; the tree has no
        cycles, so evaluating in :meth:`tree_order` is well defined. Raises
        :class:`UnreachedAgentsError` when some agent is not reached.
        """
        self.validate()
        out = self.listeners()
        parent = [-2] * self.n
        parent[self.leader] = -1
        queue = deque([self.leader])
        while queue:
            j = queue.popleft()
            for i in out[j]:
                if parent[i] == -2:
                    parent[i] = j
                    queue.append(i)
        return tuple(parent)

    def tree_order(self) -> tuple[int, ...]:
        """Agents ordered so that every parent comes before its children (leader first)."""
        parent = self.parent_tree()
        depth = self.tree_depths(parent)
        return tuple(sorted(range(self.n), key=lambda k: (depth[k], k)))

    def tree_depths(self, parent: Sequence[int] | None = None) -> tuple[int, ...]:
        """Hop count of each agent from the leader along :meth:`parent_tree` (leader 0)."""
        parent = self.parent_tree() if parent is None else parent
        depth: list[int] = []
        for k in range(self.n):
            d, cur = 0, k
            while parent[cur] != -1:
                cur = parent[cur]
                d += 1
            depth.append(d)
        return tuple(depth)
