"""Communication graphs: ring, path, complete, or an explicit edge list.

A graph is a tuple of sorted neighbour tuples, one per robot. Sorted order fixes the
summation order of the consensus term, so every process adds the same floats in the
same order (bit-for-bit agreement between the simulator and the robot processes).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

Graph = tuple[tuple[int, ...], ...]


def from_edges(n: int, edges: Iterable[Sequence[int]]) -> Graph:
    """Undirected graph on robots 0..n-1; raises ValueError on bad edges."""
    nbrs: list[set[int]] = [set() for _ in range(n)]
    for e in edges:
        if len(e) != 2:
            raise ValueError(f"edge {list(e)} does not have two ends")
        i, j = int(e[0]), int(e[1])
        if not (0 <= i < n and 0 <= j < n):
            raise ValueError(f"edge {[i, j]} names a robot outside 0..{n - 1}")
        if i == j:
            raise ValueError(f"edge {[i, j]} is a self-loop")
        nbrs[i].add(j)
        nbrs[j].add(i)
    return tuple(tuple(sorted(s)) for s in nbrs)


def ring(n: int) -> Graph:
    if n <= 2:
        return path(n)
    return from_edges(n, [(i, (i + 1) % n) for i in range(n)])


def path(n: int) -> Graph:
    return from_edges(n, [(i, i + 1) for i in range(n - 1)])


def complete(n: int) -> Graph:
    return from_edges(n, [(i, j) for i in range(n) for j in range(i + 1, n)])


NAMED = {"ring": ring, "path": path, "complete": complete}


def unreachable(g: Graph) -> list[int]:
    """The robots no path links to robot 0 (empty: connected)."""
    seen, stack = {0}, [0]
    while stack:
        for j in g[stack.pop()]:
            if j not in seen:
                seen.add(j)
                stack.append(j)
    return [i for i in range(len(g)) if i not in seen]


def is_connected(g: Graph) -> bool:
    return bool(g) and not unreachable(g)


def edges(g: Graph) -> list[tuple[int, int]]:
    return [(i, j) for i, ns in enumerate(g) for j in ns if i < j]


def max_degree(g: Graph) -> int:
    return max((len(ns) for ns in g), default=0)
