"""Formations: slots around the centroid, relative offsets, shapes and consistency of edge offsets.

A formation of ``N`` agents is a set of slots ``s_i`` (metres, paper axes x north, y east) relative
to the formation centroid. The formation is achieved when ``x_i - x_j = s_i - s_j`` for every pair,
i.e. when ``x_i - s_i`` is the same point for all agents; that point is then the centroid
``sum_i w_i x_i`` of any weights with ``sum_i w_i s_i = 0`` and ``sum_i w_i = 1``.

The paper's triangle (eqs. 18-22)
---------------------------------
For the cyclic topology the paper prints (1-based vehicles, ``c = cos(pi/6)``, ``h = sin(pi/6)``)::

    (18) x1 - x2 =  r c,   y1 - y2 = r h
    (19) x3 - x1 = -r c,   y3 - y1 = -r h
    (20) x2 - x3 =  0,     y2 - y3 = 2 r h = r

Around the cycle 1 -> 2 -> 3 -> 1 the offsets must sum to zero; the x offsets do, but the printed
y offsets sum to ``r/2 + r - r/2 = r``: (18) has the wrong sign. (19), (20) and the initial
conditions (vehicle 1 at x = 0, vehicles 2 and 3 at x = -2 m, y = +0.5 m and -0.5 m) imply
``y1 - y2 = -r h``: vehicle 1 ahead on +x, vehicles 2 and 3 behind at ``y = +r/2`` and ``-r/2``, an
equilateral triangle of side ``r``. :func:`paper_triangle` is that triangle (0-based: vehicle 0
ahead, 1 at +y, 2 at -y); :func:`from_edge_offsets` rejects the printed (18)-(20) and accepts the
corrected set.

Rotation sense
--------------
:meth:`Formation.rotated` turns the formation by a heading angle in the sense of yaw: positive
angles turn +x (north) towards +y (east), ``R(a) = [[cos a, -sin a], [sin a, cos a]]`` acting on
``(x, y)``. Shapes face +x (the direction of travel) with vehicle 0 in front where that means
anything.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.errors import FormationError

FloatArray = NDArray[np.float64]

CONSISTENCY_TOL_M = 1e-9
SHAPES = ("triangle", "paper_triangle", "line", "v", "v_shape", "polygon", "circle", "grid")


class InconsistentOffsetsError(FormationError):
    """Edge offsets that no placement satisfies.

    ``residual_m`` is the largest per-edge residual of the least-squares placement (m), ``edges``
    the offending edges (those on a cycle that does not close) and ``cycles`` each such cycle as a
    list of agents with its closure error ``(dx, dy)`` in metres.
    """

    def __init__(
        self,
        residual_m: float,
        edges: tuple[tuple[int, int], ...],
        cycles: tuple[tuple[tuple[int, ...], tuple[float, float]], ...],
    ) -> None:
        self.residual_m = residual_m
        self.edges = edges
        self.cycles = cycles
        parts = [
            f"cycle {' -> '.join(map(str, c))} does not close by ({d[0]:.6g}, {d[1]:.6g}) m"
            for c, d in cycles
        ]
        super().__init__(
            f"formation offsets are inconsistent (largest least-squares residual "
            f"{residual_m:.3g} m > {CONSISTENCY_TOL_M:g} m): "
            + "; ".join(parts)
            + f"; offending edges (i, j) [x_i - x_j]: {', '.join(map(str, edges))}"
        )


def _rotation(angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True, eq=False)
class Formation:
    """Slots ``slots_m`` (N, 2), paper axes (x north, y east), metres, relative to the centroid.

    The shape constructors return slots with mean 0 (the uniform centroid at the origin); use
    :meth:`centred` with :meth:`coordinator.law.graph.Graph.centroid_weights` for an unbalanced
    graph. The array is stored as a read-only float copy. Equality is exact array equality.
    """

    slots_m: FloatArray

    def __post_init__(self) -> None:
        slots = np.array(self.slots_m, dtype=float, copy=True)
        if slots.ndim != 2 or slots.shape[1] != 2 or slots.shape[0] < 1:
            raise FormationError(f"formation slots must have shape (N, 2), got {slots.shape}")
        if not np.all(np.isfinite(slots)):
            raise FormationError("formation slots must be finite")
        slots.setflags(write=False)
        object.__setattr__(self, "slots_m", slots)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Formation):
            return NotImplemented
        return bool(np.array_equal(self.slots_m, other.slots_m))

    __hash__ = None  # type: ignore[assignment]

    @property
    def n(self) -> int:
        """Number of agents."""
        return int(self.slots_m.shape[0])

    def offset(self, i: int, j: int) -> FloatArray:
        """Desired ``x_i - x_j = s_i - s_j`` (m, shape (2,))."""
        d: FloatArray = self.slots_m[i] - self.slots_m[j]
        return d

    def edge_offsets(self, edges: Sequence[tuple[int, int]]) -> dict[tuple[int, int], FloatArray]:
        """``{(i, j): s_i - s_j}`` for each edge (e.g. ``graph.edges()``)."""
        return {(i, j): self.offset(i, j) for i, j in edges}

    def laplacian_offsets(self, laplacian: ArrayLike) -> FloatArray:
        """``L s`` (N, 2): row i is ``sum_{j in N_i} (s_i - s_j)``, the law's formation term."""
        lap = np.asarray(laplacian, dtype=float)
        if lap.shape != (self.n, self.n):
            raise FormationError(f"Laplacian shape {lap.shape} does not fit {self.n} slots")
        return lap @ self.slots_m

    def centroid_m(self, weights: ArrayLike | None = None) -> FloatArray:
        """``sum_i w_i s_i`` (uniform ``w = 1/N`` by default), shape (2,)."""
        w = self._weights(weights)
        return w @ self.slots_m

    def scaled(self, f: float) -> Formation:
        """Slots multiplied by ``f`` (about the origin)."""
        if not math.isfinite(f):
            raise FormationError(f"scale factor must be finite, got {f!r}")
        return Formation(self.slots_m * f)

    def rotated(self, angle_rad: float) -> Formation:
        """Slots turned by ``angle_rad`` about the origin, in the sense of yaw (+x towards +y)."""
        return Formation(self.slots_m @ _rotation(angle_rad).T)

    def centred(self, weights: ArrayLike | None = None) -> Formation:
        """Slots shifted so that ``sum_i w_i s_i = 0`` (``w`` >= 0 normalised to sum 1)."""
        return Formation(self.slots_m - self.centroid_m(weights))

    def positions_m(self, centroid_m: ArrayLike, weights: ArrayLike | None = None) -> FloatArray:
        """Absolute targets ``c + s_i - sum_k w_k s_k`` (N, 2) for a centroid ``c`` (2,)."""
        c = np.asarray(centroid_m, dtype=float).reshape(2)
        return c + self.centred(weights).slots_m

    def min_separation_m(self) -> float:
        """Smallest distance between two slots (inf for a single agent)."""
        if self.n < 2:
            return math.inf
        d = self.slots_m[:, None, :] - self.slots_m[None, :, :]
        dist = np.hypot(d[..., 0], d[..., 1])
        return float(np.min(dist[np.triu_indices(self.n, 1)]))

    def _weights(self, weights: ArrayLike | None) -> FloatArray:
        if weights is None:
            return np.full(self.n, 1.0 / self.n)
        w = np.asarray(weights, dtype=float)
        if w.shape != (self.n,) or np.any(w < 0) or not np.isfinite(w).all() or w.sum() <= 0:
            raise FormationError(
                f"centroid weights must be {self.n} non-negative numbers with a positive sum"
            )
        w_norm: FloatArray = w / w.sum()
        return w_norm


# ---------------------------------------------------------------------- shapes
def _mean_zero(slots: ArrayLike) -> Formation:
    s = np.asarray(slots, dtype=float)
    return Formation(s - s.mean(axis=0))


def _check(n: int, size_m: float, what: str, minimum: int = 1) -> None:
    if not isinstance(n, int | np.integer) or n < minimum:
        raise FormationError(f"{what} needs at least {minimum} agents, got {n!r}")
    if not (math.isfinite(size_m) and size_m > 0):
        raise FormationError(f"{what}: size must be a positive length in metres, got {size_m!r}")


def paper_triangle(side_m: float) -> Formation:
    """The paper's equilateral triangle of side ``r`` (eqs. 19-20 with (18) corrected).

    Vehicle 0 ahead at ``(2h/3, 0)``, vehicles 1 and 2 behind at ``(-h/3, +r/2)`` and
    ``(-h/3, -r/2)``, ``h = r cos(pi/6)``; mean 0. Offsets: ``s0 - s1 = (r cos(pi/6), -r/2)``,
    ``s2 - s0 = (-r cos(pi/6), -r/2)``, ``s1 - s2 = (0, r)``.
    """
    _check(3, side_m, "paper_triangle", 3)
    h = side_m * math.cos(math.pi / 6)
    return _mean_zero([[h, 0.0], [0.0, side_m / 2], [0.0, -side_m / 2]])


def line(n: int, spacing_m: float) -> Formation:
    """In trail along x: vehicle 0 in front, vehicle k at ``x = -k spacing`` (then mean 0)."""
    _check(n, spacing_m, "line")
    return _mean_zero(np.column_stack([-spacing_m * np.arange(n), np.zeros(n)]))


def v_shape(n: int, spacing_m: float, angle_rad: float = math.pi / 3) -> Formation:
    """A V opening backwards: vehicle 0 at the apex (front), arms at ``+-angle_rad/2`` from -x.

    ``angle_rad`` is the full opening angle between the arms, in (0, pi). Odd vehicles go on the +y
    arm, even ones on the -y arm; vehicle ``k`` is ``ceil(k/2)`` spacings from the apex. With
    ``n = 3`` and ``angle_rad = pi/3`` this is :func:`paper_triangle` of side ``spacing_m``.
    """
    _check(n, spacing_m, "v_shape")
    if not 0.0 < angle_rad < math.pi:
        raise FormationError(f"v_shape: opening angle must be in (0, pi) rad, got {angle_rad!r}")
    half = angle_rad / 2.0
    slots = np.zeros((n, 2))
    for k in range(1, n):
        rank = (k + 1) // 2
        side = 1.0 if k % 2 == 1 else -1.0
        slots[k] = rank * spacing_m * np.array([-math.cos(half), side * math.sin(half)])
    return _mean_zero(slots)


def polygon(n: int, radius_m: float) -> Formation:
    """Regular polygon on a circle of ``radius_m``: vehicle k at heading ``2 pi k / n`` from +x.

    Vehicle 0 in front on +x, the others following in the yaw sense (+x towards +y). With ``n = 3``
    and ``radius_m = r / sqrt(3)`` this is :func:`paper_triangle` of side ``r``.
    """
    _check(n, radius_m, "polygon")
    a = 2.0 * np.pi * np.arange(n) / n
    slots = radius_m * np.column_stack([np.cos(a), np.sin(a)])
    if n == 1:
        slots = np.zeros((1, 2))
    return _mean_zero(slots)


circle = polygon


def grid(n: int, spacing_m: float, cols: int | None = None) -> Formation:
    """Rows across y, filled row by row from the front: vehicle k at row ``k // cols`` (x =
    ``-row spacing``), column ``k % cols`` (y = ``col spacing``), then mean 0.

    ``cols`` defaults to ``ceil(sqrt(n))``.
    """
    _check(n, spacing_m, "grid")
    cols = math.ceil(math.sqrt(n)) if cols is None else cols
    if cols < 1:
        raise FormationError(f"grid: cols must be >= 1, got {cols!r}")
    k = np.arange(n)
    return _mean_zero(np.column_stack([-spacing_m * (k // cols), spacing_m * (k % cols)]))


def make(shape: str, n: int, size_m: float, rotation_rad: float = 0.0) -> Formation:
    """A shape by name for configurations, mean 0, then rotated by ``rotation_rad`` (yaw sense).

    ``size_m`` is the side (``"triangle"``, needs ``n = 3``), the spacing (``"line"``, ``"v"``
    with a 60 degree opening, ``"grid"``) or the radius (``"polygon"``, ``"circle"``).
    """
    if shape in ("triangle", "paper_triangle"):
        if n != 3:
            raise FormationError(f"formation 'triangle' is for 3 agents, got n = {n}")
        f = paper_triangle(size_m)
    elif shape == "line":
        f = line(n, size_m)
    elif shape in ("v", "v_shape"):
        f = v_shape(n, size_m)
    elif shape in ("polygon", "circle"):
        f = polygon(n, size_m)
    elif shape == "grid":
        f = grid(n, size_m)
    else:
        raise FormationError(f"unknown formation shape {shape!r}; known: {', '.join(SHAPES)}")
    return f.rotated(rotation_rad) if rotation_rad else f


# ---------------------------------------------------------------------- offsets -> slots
def from_edge_offsets(
    n: int, offsets: Mapping[tuple[int, int], ArrayLike], tol_m: float = CONSISTENCY_TOL_M
) -> Formation:
    """The formation (mean 0) whose slots satisfy ``s_i - s_j = d_ij`` for every given edge.

    With the edge-incidence matrix ``B`` (one row per edge, ``+1`` at i, ``-1`` at j) the slots
    solve ``B S = D`` in the least-squares sense (``D`` the (m, 2) offsets); the solution is unique
    up to a translation when the edges connect all agents, fixed here by ``mean(S) = 0``. The
    offsets are consistent exactly when they sum to zero around every cycle, i.e. when the residual
    ``B S - D`` vanishes. A per-edge residual above ``tol_m`` raises
    :class:`InconsistentOffsetsError` naming each fundamental cycle (of a BFS spanning tree) that
    does not close, its closure error and the edges on it. Edges that leave some agent unconnected
    raise :class:`FormationError` naming the agents.
    """
    if not isinstance(n, int | np.integer) or n < 1:
        raise FormationError(f"from_edge_offsets needs n >= 1 agents, got {n!r}")
    edges: list[tuple[int, int]] = []
    rows: list[FloatArray] = []
    for (i, j), d in offsets.items():
        i, j = int(i), int(j)
        if not (0 <= i < n and 0 <= j < n):
            raise FormationError(f"offset edge ({i}, {j}) names an agent outside 0..{n - 1}")
        if i == j:
            raise FormationError(f"offset edge ({i}, {i}) relates an agent to itself")
        dv = np.asarray(d, dtype=float).reshape(-1)
        if dv.shape != (2,) or not np.isfinite(dv).all():
            raise FormationError(f"offset of edge ({i}, {j}) must be a finite (dx, dy), got {d!r}")
        edges.append((i, j))
        rows.append(dv)
    # connectivity of the (undirected) offset graph
    adj: list[list[tuple[int, int]]] = [[] for _ in range(n)]  # (other agent, edge index)
    for k, (i, j) in enumerate(edges):
        adj[i].append((j, k))
        adj[j].append((i, k))
    parent: dict[int, tuple[int, int]] = {0: (-1, -1)}
    queue = deque([0])
    while queue:
        a = queue.popleft()
        for b, k in adj[a]:
            if b not in parent:
                parent[b] = (a, k)
                queue.append(b)
    loose = [k for k in range(n) if k not in parent]
    if loose:
        raise FormationError(
            f"formation offsets do not relate agent(s) {', '.join(map(str, loose))} "
            f"(0-based) to agent 0: add offsets that connect every agent"
        )
    if not edges:
        return Formation(np.zeros((n, 2)))
    inc = np.zeros((len(edges), n))
    for k, (i, j) in enumerate(edges):
        inc[k, i] += 1.0
        inc[k, j] -= 1.0
    d_all = np.vstack(rows)
    slots, *_ = np.linalg.lstsq(inc, d_all, rcond=None)
    residual = inc @ slots - d_all
    worst = float(np.max(np.hypot(residual[:, 0], residual[:, 1])))
    if worst > tol_m:
        raise _inconsistency(n, edges, d_all, parent, worst, tol_m)
    return _mean_zero(slots)


def _inconsistency(
    n: int,
    edges: list[tuple[int, int]],
    d_all: FloatArray,
    parent: dict[int, tuple[int, int]],
    worst: float,
    tol_m: float,
) -> InconsistentOffsetsError:
    """Closure errors of the fundamental cycles of the BFS tree ``parent``."""
    tree_edges = {k for (_, k) in parent.values() if k >= 0}
    # tree potential: p[b] = p[a] + (s_b - s_a) along tree edges
    pot = {0: np.zeros(2)}
    order = sorted(parent, key=lambda a: _depth(parent, a))
    for b in order:
        a, k = parent[b]
        if a < 0:
            continue
        i, j = edges[k]
        pot[b] = pot[a] + (d_all[k] if b == i else -d_all[k])

    def path_to_root(a: int) -> list[int]:
        out = [a]
        while parent[out[-1]][0] >= 0:
            out.append(parent[out[-1]][0])
        return out

    found: list[tuple[float, int, tuple[int, ...], FloatArray]] = []
    for k, (i, j) in enumerate(edges):
        if k in tree_edges:
            continue
        # around i -> (tree) -> j -> (edge k) -> i the given offsets sum to pot_j - pot_i + d_k
        loop_sum = pot[j] - pot[i] + d_all[k]
        pi, pj = path_to_root(i), path_to_root(j)
        common = next(a for a in pi if a in set(pj))
        cyc = (*pi[: pi.index(common) + 1], *pj[: pj.index(common)][::-1], i)
        found.append((float(np.hypot(*loop_sum)), k, cyc, loop_sum))
    bad = [c for c in found if c[0] > tol_m] or [c for c in found if c[0] > 0.0]
    bad_cycles: list[tuple[tuple[int, ...], tuple[float, float]]] = []
    bad_edges: set[tuple[int, int]] = set()
    for _, k, cyc, loop_sum in sorted(bad, key=lambda c: -c[0]):
        dx, dy = (0.0 if abs(v) <= tol_m else float(v) for v in loop_sum)
        bad_cycles.append((cyc, (dx, dy)))
        bad_edges.add(edges[k])
        for a, b in itertools.pairwise(cyc[:-1]):  # the tree steps i .. j
            kk = parent[a][1] if parent[a][0] == b else parent[b][1]
            bad_edges.add(edges[kk])
    return InconsistentOffsetsError(worst, tuple(sorted(bad_edges)), tuple(bad_cycles))


def _depth(parent: dict[int, tuple[int, int]], a: int) -> int:
    d = 0
    while parent[a][0] >= 0:
        a = parent[a][0]
        d += 1
    return d
