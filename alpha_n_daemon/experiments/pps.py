"""PPS: the paper's Fig. 7 (the Path Planning System), reproduced on the simulated robot.

One-way deliveries along generated paths of about 40 m made of 4 to 12 grid legs (the
"grid number"; the trials dealt round-robin over it), each leg joined to the next by a
90-degree turn, 1-2 m cells, corridors 1.0-1.5 m wide, 17 tags on the path (one every
2.5 m, the RRS's best spacing; more when there are more nodes). One or two obstacles
(boxes, bins, chairs of 0.1-0.2 m radius) stand on the route, each on its own leg, at
least 1.2 m from the leg's ends, across the robot's straight line (it must drive round
them) and leaving at least 0.45 m free on the far side. Systematic odometry errors are
drawn per trial as in the RRS. Success: the mission completes with no collision (obstacle
or wall).
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any, TypedDict

from alpha_n_daemon.experiments import common, floors

NAME = "pps"
TITLE = "PPS (Fig. 7): success against the grid number on a 40 m path with obstacles"
GRID_BUCKETS = tuple(range(4, 13))
PATH_M = 40.0
TAGS = 17
#: a trial that has not delivered after this long has failed (the nominal run is ~150 s)
MISSION_TIMEOUT_S = 600.0
OBSTACLE_RADIUS_M = (0.1, 0.2)
END_CLEARANCE_M = 1.2  # obstacle to the leg's ends (the nodes, where the robot turns)
FAR_GAP_M = 0.45  # free width left beside an obstacle: the robot needs 0.3 m and a margin
CLASSES = ("box", "bin", "chair")
_SALT = 0x505053
SUCCESS = ("the mission completed (destination reached, its tag verified) with no collision "
           "with an obstacle or a wall")
DESIGN = {
    "path_m": PATH_M, "grid_buckets": list(GRID_BUCKETS), "tags": TAGS, "obstacles": [1, 2],
    "obstacle_radius_m": list(OBSTACLE_RADIUS_M), "end_clearance_m": END_CLEARANCE_M,
    "far_gap_m": FAR_GAP_M, "cell_sizes_m": list(floors.CELL_SIZES_M),
    "corridor_width_m": list(floors.CORRIDOR_WIDTH_M), "mission_timeout_s": MISSION_TIMEOUT_S,
    "systematic_errors": "uniform in [-d, +d] per trial, d = the base config's value",
}


class PaperFigure(TypedDict):
    """The paper's result that the report and the plot set beside the simulation's."""

    best_success: float
    at: str
    best_grids: list[int]
    source: str


PAPER: PaperFigure = {"best_success": 0.853, "at": "3-4 grids on a 40 m path",
                      "best_grids": [3, 4], "source": "Alpha-N paper, Fig. 7 (500 trials)"}
BUCKETS = [("grids", float(g)) for g in GRID_BUCKETS]


def plan(trials: int, seed: int) -> list[dict[str, Any]]:
    """The trial specs: trial i has 4 + (i mod 9) legs, its seed from (seed, i)."""
    return [{"index": i, "seed": common.trial_seed(seed, i), "sweep": "grids",
             "value": float(GRID_BUCKETS[i % len(GRID_BUCKETS)])} for i in range(trials)]


def place_obstacles(path: floors.PathFloor, rng, count: int,
                    robot_radius_m: float) -> list[dict[str, Any]]:
    """`count` obstacles on distinct legs of the path (as many as there are legs long
    enough), each across the robot's line and passable on one side."""
    half_w = path.corridor_width_m / 2
    legs = [i for i, n in enumerate(path.leg_cells)
            if n * path.cell_size_m >= 2 * END_CLEARANCE_M + 0.2]
    if not legs:  # short legs only: the longest one, obstacle in its middle
        legs = [max(range(path.legs), key=lambda i: path.leg_cells[i])]
    chosen = rng.choice(len(legs), size=min(count, len(legs)), replace=False)
    out = []
    for k in sorted(int(c) for c in chosen):
        leg = legs[k]
        length = path.leg_cells[leg] * path.cell_size_m
        margin = min(END_CLEARANCE_M, length / 2)
        along = float(rng.uniform(margin, length - margin))
        radius = round(float(rng.uniform(*OBSTACLE_RADIUS_M)), 3)
        # across the line: |offset| < radius + robot radius (with 5 cm to spare), and the
        # far side keeps FAR_GAP_M: half_w + |offset| - radius >= FAR_GAP_M
        lo = max(0.0, radius + FAR_GAP_M - half_w)
        hi = radius + robot_radius_m - 0.05
        offset = float(rng.uniform(lo, max(lo, hi))) * (1.0 if rng.random() < 0.5 else -1.0)
        row, col = floors.point_on_leg(path, leg, along, offset)
        out.append({"row": round(row, 4), "col": round(col, 4), "radius_m": radius,
                    "cls": str(CLASSES[int(rng.integers(len(CLASSES)))])})
    return out


def trial_config(spec: dict[str, Any],
                 base: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The trial's config and the parameters drawn for it (kept in its record), from its
    seed alone."""
    rng = common.spec_rng(spec["seed"], _SALT)
    legs = int(spec["value"])
    count = int(rng.integers(1, 3))
    systematic = common.systematic_errors(rng, base["simulation"], "uniform")
    path = floors.path_floor(spec["seed"], PATH_M, legs, max(TAGS, legs + 1))
    obstacles = place_obstacles(path, rng, count, float(base["robot"]["radius_m"]))
    simulation = {"seed": spec["seed"], "obstacles": obstacles, **systematic}
    raw = floors.config_for(path.map, path.missions, base, simulation,
                            runtime={"mission_timeout_s": MISSION_TIMEOUT_S})
    return raw, {"legs": legs, "tags": path.tags, "obstacles": len(obstacles), **systematic,
                 "path_m": path.length_m, "cell_size_m": path.cell_size_m,
                 "corridor_width_m": path.corridor_width_m}


def success(record: dict[str, Any]) -> bool:
    return record["status"] == "completed" and record["collisions"] == 0


def summarize(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return common.bucket_summary(records, lambda r: (r["sweep"], float(r["value"])), BUCKETS)


def noise_model(base: dict[str, Any]) -> dict[str, Any]:
    return common.base_noise(base)


def caption(doc: dict[str, Any]) -> str:
    return (f"{doc['trials']} simulated one-way deliveries (seed {doc['seed']}) on generated "
            f"~{PATH_M:g} m paths of 4-12 straight legs (the grid number) with 90-degree turns, "
            f"{TAGS} tags on each, 1-2 obstacles across the route. Noise: "
            f"{common.noise_text(doc['noise_model'])}. Success: {SUCCESS}. Error bars: Wilson "
            f"95% intervals. Dashed: the paper's best, {PAPER['best_success']:.1%} at "
            f"{PAPER['at']} (marked at 3.5 grids; this sweep starts at 4).")


def plot(doc: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    buckets = doc["buckets"]
    best = PAPER["best_success"] * 100
    fig, ax = plt.subplots(figsize=(8, 5.4))
    if buckets:
        common.rate_axes(ax, buckets, [b["bucket"][1] for b in buckets], "simulation")
    ax.axhline(best, ls="--", color="tab:red", label=f"paper best {best:.1f}%")
    ax.plot([3.5], [best], "*", color="tab:red", ms=12, label=f"paper: {PAPER['at']}")
    ax.set_xlim(2.8, 12.5)
    ax.set_xticks(range(3, 13))
    ax.set_xlabel(f"grid number: straight legs on the ~{PATH_M:g} m path")
    ax.set_title(TITLE, fontsize=10)
    ax.legend(loc="best", fontsize=8)
    fig.text(0.01, 0.01, textwrap.fill(caption(doc), 140), fontsize=6.5, va="bottom")
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
