"""The localization benchmark's trials (scripts/bench_localization.py runs and reports them).

For each floor family and each of N seeds: one generated floor (family seed
`floor_seed + i`), one of its missions, one simulation seed; that same mission is run under
every noise setting, with tags at the nodes only and again with corridor tags every 3 m, so
the settings are compared on the same floors and the same random streams:

- random: the base config's random noise, systematic odometry errors zeroed;
- systematic: the base config's systematic errors at their full magnitude, the sign of each
  random per seed (the same signs in the settings below);
- slip0.002, slip0.005: as systematic, with `wheel_slip` raised to 0.002 and 0.005.

Report seeds start at 1000 by default (`floor_seed`); develop and test on seeds below that,
so the reported floors were never tuned against.
"""

from __future__ import annotations

from typing import Any

from alpha_n_daemon.experiments import common, floors

NAME = "localization"
SETTINGS: dict[str, dict[str, Any]] = {
    "random": {"systematic": "zero"},
    "systematic": {"systematic": "sign"},
    "slip0.002": {"systematic": "sign", "wheel_slip": 0.002},
    "slip0.005": {"systematic": "sign", "wheel_slip": 0.005},
}
TAGS: dict[str, float | None] = {"nodes": None, "corridor3m": 3.0}
REPORT_FLOOR_SEED = 1000
MISSION_TIMEOUT_S = 1200.0
_SALT = 0x4C4F43


def plan(families: list[str], seeds: int, floor_seed: int = REPORT_FLOOR_SEED,
         settings: list[str] | None = None, tags: list[str] | None = None) -> list[dict[str, Any]]:
    settings = list(SETTINGS) if settings is None else settings
    tags = list(TAGS) if tags is None else tags
    specs: list[dict[str, Any]] = []
    for family in families:
        if family not in floors.FAMILIES:
            known = ", ".join(floors.FAMILIES)
            raise ValueError(f"unknown floor family {family!r} (known: {known})")
        for i in range(seeds):
            fseed = floor_seed + i
            seed = common.trial_seed(fseed, list(floors.FAMILIES).index(family))
            for setting in settings:
                for tag_mode in tags:
                    specs.append({"index": len(specs), "family": family, "floor_seed": fseed,
                                  "seed": seed, "setting": setting, "tags": tag_mode})
    return specs


def trial_config(spec: dict[str, Any],
                 base: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The trial's config and what was drawn for it (kept in its record)."""
    floor = floors.FAMILIES[spec["family"]](spec["floor_seed"])
    rng = common.spec_rng(spec["seed"], _SALT)
    source, destination = floor.missions[int(rng.integers(len(floor.missions)))]
    setting = SETTINGS[spec["setting"]]
    systematic = common.systematic_errors(rng, base["simulation"], setting["systematic"])
    simulation = {"seed": spec["seed"], **systematic}
    if "wheel_slip" in setting:
        simulation["wheel_slip"] = setting["wheel_slip"]
    floor_map = dict(floor.map)
    spacing = TAGS[spec["tags"]]
    if spacing is not None:
        floor_map["tag_spacing_m"] = spacing
    raw = floors.config_for(floor_map, [(source, destination)], base, simulation,
                            runtime={"mission_timeout_s": MISSION_TIMEOUT_S})
    return raw, {"source": source, "destination": destination, **systematic,
                 "wheel_slip": simulation.get("wheel_slip", base["simulation"]["wheel_slip"])}


def success(record: dict[str, Any]) -> bool:
    return record["status"] == "completed"


def summarize(records: list[dict[str, Any]], keys: tuple[str, ...]) -> list[dict[str, Any]]:
    """Per group of `keys` (e.g. ("setting", "tags")): missions completed, tags read on the
    first pass, relocation scans that found a tag, corridor tags missed, wall time."""
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    order = {k: i for i, k in enumerate([*SETTINGS, *TAGS, *floors.FAMILIES])}
    rows = []
    for group in sorted(groups, key=lambda g: [order.get(v, 99) for v in g]):
        rs = groups[group]
        n = len(rs)
        done = sum(r["status"] == "completed" for r in rs)
        expected = sum(r["tags_expected"] for r in rs)
        first = sum(r["tags_first_pass"] for r in rs)
        scans = sum(r["relocations_found"] + r["relocations_lost"] for r in rs)
        found = sum(r["relocations_found"] for r in rs)
        lo, hi = common.wilson_interval(done, n)
        rows.append({
            **dict(zip(keys, group)), "missions": n, "completed": done,
            "completed_rate": done / n, "completed_ci95": [round(lo, 4), round(hi, 4)],
            "tags_expected": expected, "tags_first_pass": first,
            "first_pass_rate": first / expected if expected else None,
            "relocation_scans": scans, "relocations_found": found,
            "found_rate": found / scans if scans else None,
            "corridor_tags_missed": sum(r["corridor_tags_missed"] for r in rs),
            "errors": sum(r["status"] == "error" for r in rs),
            "wall_s": round(sum(r["wall_s"] for r in rs), 1),
        })
    return rows
