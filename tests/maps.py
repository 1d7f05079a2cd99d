"""Small floor maps for tests, as TOML text (the same path a user's config takes)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

OFFICE_NODES = [("A", 0, 0), ("B", 0, 5), ("C", 0, 13), ("D", 6, 0), ("E", 6, 5), ("F", 6, 13),
                ("G", 10, 5), ("H", 10, 13)]
OFFICE_EDGES = [("A", "B"), ("B", "C"), ("A", "D"), ("B", "E", 9.0), ("C", "F", 7.5), ("D", "E"),
                ("E", "F"), ("E", "G"), ("F", "H")]


def map_toml(
    nodes: Iterable[tuple[str, int, int]],
    edges: Iterable[Sequence],
    cell_size_m: float = 1.0,
    extra: str = "",
) -> str:
    """TOML for a map; an edge is (from, to) or (from, to, weight_m) or
    (from, to, weight_m | None, bidirectional)."""
    lines = [extra, "[map]", f"cell_size_m = {cell_size_m}"]
    for node_id, row, col in nodes:
        lines += ["[[map.nodes]]", f'id = "{node_id}"', f"row = {row}", f"col = {col}"]
    for edge in edges:
        lines += ["[[map.edges]]", f'from = "{edge[0]}"', f'to = "{edge[1]}"']
        if len(edge) > 2 and edge[2] is not None:
            lines.append(f"weight_m = {edge[2]}")
        if len(edge) > 3:
            lines.append(f"bidirectional = {'true' if edge[3] else 'false'}")
    return "\n".join(lines) + "\n"


def office_toml(extra: str = "") -> str:
    return map_toml(OFFICE_NODES, OFFICE_EDGES, extra=extra)
