"""Dijkstra's shortest paths over a CSR graph, in the paper's terms (section 3, eq. 1-4).

- `D` is the paper's auxiliary vector: D[i] is the length of the shortest path found so far
  from the source U to node i, infinity until a path is found (eq. 1-2).
- `arcs[j][k]` is the weight of the arc j -> k, infinity where there is none; stored sparsely
  (see floor_map.py), so an absent arc is simply not listed.
- Each settled node j relaxes its arcs: if D[j] + arcs[j][k] < D[k] (eq. 3) then
  D[k] = D[j] + arcs[j][k] (eq. 4), remembering j as k's predecessor for the route.

The next node to settle is taken from a binary heap (lazy deletion), which is what makes it
fast enough for building-sized maps. Compiled with numba: the same code, run as machine code;
`cache=True` keeps the compiled form between runs.
"""

from __future__ import annotations

import numpy as np
from numba import njit

NO_TARGET = -1


@njit(cache=True, nogil=True)
def _heap_push(keys, vals, size, key, val):
    i = size
    keys[i] = key
    vals[i] = val
    while i > 0:
        parent = (i - 1) >> 1
        if keys[parent] <= keys[i]:
            break
        keys[parent], keys[i] = keys[i], keys[parent]
        vals[parent], vals[i] = vals[i], vals[parent]
        i = parent
    return size + 1


@njit(cache=True, nogil=True)
def _heap_pop(keys, vals, size):
    key = keys[0]
    val = vals[0]
    size -= 1
    keys[0] = keys[size]
    vals[0] = vals[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        child = left
        if left + 1 < size and keys[left + 1] < keys[left]:
            child = left + 1
        if keys[i] <= keys[child]:
            break
        keys[child], keys[i] = keys[i], keys[child]
        vals[child], vals[i] = vals[i], vals[child]
        i = child
    return key, val, size


@njit(cache=True, nogil=True)
def dijkstra_csr(indptr, indices, arcs, blocked, source, target):
    """Shortest distances from `source` (all nodes, or until `target` is settled).

    Returns (D, predecessor); D[i] is inf and predecessor[i] is -1 where i is unreachable
    (or, with a target, not settled before the target). `blocked[e]` removes arc e.
    """
    n = indptr.shape[0] - 1
    D = np.full(n, np.inf)
    predecessor = np.full(n, -1, np.int64)
    settled = np.zeros(n, np.bool_)
    # Lazy deletion: a node may sit in the heap once per improvement, at most once per arc.
    keys = np.empty(indices.shape[0] + 1, np.float64)
    vals = np.empty(indices.shape[0] + 1, np.int64)
    D[source] = 0.0
    size = _heap_push(keys, vals, 0, 0.0, source)
    while size > 0:
        d_j, j, size = _heap_pop(keys, vals, size)
        if settled[j] or d_j > D[j]:
            continue
        settled[j] = True
        if j == target:
            break
        for e in range(indptr[j], indptr[j + 1]):
            if blocked[e]:
                continue
            k = indices[e]
            if settled[k]:
                continue
            candidate = D[j] + arcs[e]
            if candidate < D[k]:  # eq. 3
                D[k] = candidate  # eq. 4
                predecessor[k] = j
                size = _heap_push(keys, vals, size, candidate, k)
    return D, predecessor


def path_to(predecessor: np.ndarray, source: int, target: int) -> list[int]:
    """Node indices from source to target by walking predecessors back; [] if none."""
    if source == target:
        return [source]
    if predecessor[target] < 0:
        return []
    path = [target]
    while path[-1] != source:
        path.append(int(predecessor[path[-1]]))
    path.reverse()
    return path
