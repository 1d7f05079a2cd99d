"""Route planning on the floor graph: Dijkstra (paper eq. 1-4) and the Grid Count Method."""

from alpha_n_daemon.planning.floor_map import FloorMap, MapNode
from alpha_n_daemon.planning.grid_count import GridMove, Turn, grid_moves
from alpha_n_daemon.planning.planner import NoRouteError, Route, RoutePlanner, UnknownNodeError

__all__ = [
    "FloorMap",
    "GridMove",
    "MapNode",
    "NoRouteError",
    "Route",
    "RoutePlanner",
    "Turn",
    "UnknownNodeError",
    "grid_moves",
]
