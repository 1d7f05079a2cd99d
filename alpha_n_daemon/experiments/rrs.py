"""RRS: the paper's Fig. 6 (the RFID Reading System), reproduced on the simulated robot.

Two sweeps of one-way deliveries along generated paths of 60 m (4-8 straight legs joined by
90-degree turns, 1-2 m cells, corridors 1.0-1.5 m wide), the trials dealt round-robin over
the buckets:

- tags: 5, 10, 20, 30, 40, 50 tags on the path (the nodes' tags plus corridor tags; with
  fewer tags than nodes some junctions have none), the robot set down square to its first
  corridor;
- approach angle: the robot set down 0, 2, 5 or 10 degrees off its first corridor's heading
  (`start_heading_error_deg`, the sign random per trial), with 20-30 tags on the path (the
  paper's best band).

Every trial models a different robot: its systematic odometry errors (wheel diameter ratio,
wheel scale, track) are drawn uniformly between minus and plus the base config's values.
The rest of the noise is the base config's `[simulation]`. Success: the mission completes,
i.e. the robot reaches the destination and verifies its tag.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any, TypedDict

from alpha_n_daemon.experiments import common, floors

NAME = "rrs"
TITLE = "RRS (Fig. 6): success against tags on a 60 m path and against the approach angle"
TAG_BUCKETS = (5, 10, 20, 30, 40, 50)
ANGLE_BUCKETS = (0.0, 2.0, 5.0, 10.0)
BEST_BAND_TAGS = (20, 30)
PATH_M = 60.0
LEGS = (4, 8)  # drawn per trial, inclusive
#: a trial that has not delivered after this long has failed (the nominal run is ~220 s)
MISSION_TIMEOUT_S = 900.0
_SALT = 0x525253
SUCCESS = ("the mission completed: the robot reached the destination and verified its tag "
           "(one-way missions: return_to_source = false, wait_s = 0)")
DESIGN = {
    "path_m": PATH_M, "legs": list(LEGS), "tag_buckets": list(TAG_BUCKETS),
    "angle_buckets_deg": list(ANGLE_BUCKETS), "angle_sweep_tags": list(BEST_BAND_TAGS),
    "cell_sizes_m": list(floors.CELL_SIZES_M), "corridor_width_m": list(floors.CORRIDOR_WIDTH_M),
    "mission_timeout_s": MISSION_TIMEOUT_S,
    "systematic_errors": "uniform in [-d, +d] per trial, d = the base config's value",
}


class PaperFigure(TypedDict):
    """The paper's result that the report and the plot set beside the simulation's."""

    best_success: float
    at: str
    source: str


PAPER: PaperFigure = {"best_success": 0.923, "at": "20-30 tags on a 60 m path",
                      "source": "Alpha-N paper, Fig. 6 (500 trials)"}
BUCKETS = [("tags", float(t)) for t in TAG_BUCKETS] + [("angle", a) for a in ANGLE_BUCKETS]


def plan(trials: int, seed: int) -> list[dict[str, Any]]:
    """The trial specs: trial i goes to bucket i mod 10, its seed from (seed, i)."""
    specs = []
    for i in range(trials):
        sweep, value = BUCKETS[i % len(BUCKETS)]
        specs.append({"index": i, "seed": common.trial_seed(seed, i), "sweep": sweep,
                      "value": value})
    return specs


def trial_parameters(spec: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """Everything the trial draws, from its seed alone."""
    rng = common.spec_rng(spec["seed"], _SALT)
    if spec["sweep"] == "tags":
        tags, heading = int(spec["value"]), 0.0
    else:
        tags = int(rng.integers(BEST_BAND_TAGS[0], BEST_BAND_TAGS[1] + 1))
        heading = float(spec["value"]) * (1.0 if rng.random() < 0.5 else -1.0)
    legs = int(rng.integers(LEGS[0], LEGS[1] + 1))
    systematic = common.systematic_errors(rng, base["simulation"], "uniform")
    return {"tags": tags, "heading_error_deg": heading, "legs": legs, **systematic}


def trial_config(spec: dict[str, Any],
                 base: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The trial's config and the parameters drawn for it (kept in its record)."""
    p = trial_parameters(spec, base)
    path = floors.path_floor(spec["seed"], PATH_M, p["legs"], p["tags"])
    simulation = {"seed": spec["seed"], "start_heading_error_deg": p["heading_error_deg"],
                  **{k: p[k] for k in common.SYSTEMATIC_KEYS}}
    raw = floors.config_for(path.map, path.missions, base, simulation,
                            runtime={"mission_timeout_s": MISSION_TIMEOUT_S})
    return raw, {**p, "path_m": path.length_m, "cell_size_m": path.cell_size_m,
                 "corridor_width_m": path.corridor_width_m}


def success(record: dict[str, Any]) -> bool:
    return record["status"] == "completed"


def summarize(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return common.bucket_summary(records, lambda r: (r["sweep"], float(r["value"])), BUCKETS)


def noise_model(base: dict[str, Any]) -> dict[str, Any]:
    return common.base_noise(base)


def caption(doc: dict[str, Any]) -> str:
    noise = doc["noise_model"]
    return (f"{doc['trials']} simulated one-way deliveries (seed {doc['seed']}) on generated "
            f"{PATH_M:g} m paths of {LEGS[0]}-{LEGS[1]} straight legs with 90-degree turns. "
            f"Noise: {common.noise_text(noise)}. Tags sweep: robot set down square; angle "
            f"sweep: {BEST_BAND_TAGS[0]}-{BEST_BAND_TAGS[1]} tags, start heading off by the "
            f"angle (random sign). Success: {SUCCESS}. Error bars: Wilson 95% intervals. "
            f"Dashed: the paper's best, {PAPER['best_success']:.1%} at {PAPER['at']}.")


def plot(doc: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    buckets = doc["buckets"]
    angle = [b for b in buckets if b["bucket"][0] == "angle"]
    tags = [b for b in buckets if b["bucket"][0] == "tags"]
    best = PAPER["best_success"] * 100
    fig, (ax_a, ax_t) = plt.subplots(1, 2, figsize=(11, 5.2))
    if angle:
        common.rate_axes(ax_a, angle, [b["bucket"][1] for b in angle], "simulation")
    ax_a.axhline(best, ls="--", color="tab:red", label=f"paper best {best:.1f}%")
    ax_a.set_xlabel("approach angle: start heading error (degrees, either sign)")
    ax_a.set_title(f"{BEST_BAND_TAGS[0]}-{BEST_BAND_TAGS[1]} tags on {PATH_M:g} m", fontsize=10)
    ax_a.legend(loc="best", fontsize=8)
    if tags:
        common.rate_axes(ax_t, tags, [b["bucket"][1] for b in tags], "simulation")
    ax_t.axhline(best, ls="--", color="tab:red", label=f"paper best {best:.1f}%")
    ax_t.axvspan(*BEST_BAND_TAGS, color="tab:red", alpha=0.08,
                 label=f"paper: best at {BEST_BAND_TAGS[0]}-{BEST_BAND_TAGS[1]} tags")
    ax_t.set_xlabel(f"tags on the {PATH_M:g} m path")
    ax_t.set_title("robot set down square to its first corridor", fontsize=10)
    ax_t.legend(loc="best", fontsize=8)
    fig.suptitle(TITLE, fontsize=11)
    fig.text(0.01, 0.01, textwrap.fill(caption(doc), 190), fontsize=6.5, va="bottom")
    fig.tight_layout(rect=(0, 0.12, 1, 0.95))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
