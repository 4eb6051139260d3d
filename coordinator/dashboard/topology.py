"""Naming a graph from its edges, for the dashboard's graph panel: complete, cycle,
directed_cycle, chain, star, directed_star, custom (disconnected or not) or none.
"""

from __future__ import annotations

from collections.abc import Mapping


def describe_topology(
    vehicle_ids: list[str] | tuple[str, ...], edges: tuple[tuple[str, str], ...]
) -> str:
    """Name the graph of ``edges`` (i receives from j) over ``vehicle_ids``.

    ``complete`` (every ordered pair), ``cycle`` (each agent hears exactly its two ring
    neighbours, both ways), ``directed_cycle`` (one in-neighbour each, one ring), ``chain``
    (a path, both ways), ``star`` (everyone linked to one hub only), else ``custom``; ``none``
    without edges.
    """
    ids = list(dict.fromkeys(vehicle_ids))
    for i, j in edges:
        for v in (i, j):
            if v not in ids:
                ids.append(v)
    n = len(ids)
    es = set(edges)
    if not es:
        return "none"
    if n >= 2 and len(es) == n * (n - 1):
        return "complete"
    undirected = all((j, i) in es for i, j in es)
    nbrs: dict[str, set[str]] = {v: set() for v in ids}
    for i, j in es:
        nbrs[i].add(j)
        nbrs[j].add(i)
    degrees = sorted(len(s) for s in nbrs.values())
    connected = _connected(nbrs)
    if not connected:
        return "custom (disconnected)"
    if undirected and n >= 3 and all(d == 2 for d in degrees):
        return "cycle"
    if (
        not undirected
        and len(es) == n
        and all(sum(1 for i, _ in es if i == v) == 1 for v in ids)
        and all(d == 2 for d in degrees)
    ):
        return "directed_cycle"
    if undirected and n >= 2 and degrees.count(1) == 2 and all(d <= 2 for d in degrees):
        return "chain"
    if n >= 3 and degrees[-1] == n - 1 and all(d == 1 for d in degrees[:-1]):
        return "star" if undirected else "directed_star"
    return "custom"


def _connected(nbrs: Mapping[str, set[str]]) -> bool:
    if not nbrs:
        return True
    start = next(iter(nbrs))
    seen = {start}
    todo = [start]
    while todo:
        for w in nbrs[todo.pop()]:
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return len(seen) == len(nbrs)
