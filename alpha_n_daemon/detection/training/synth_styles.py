"""Style families of the synthetic scenes: one layout, several looks.

A family is a recipe applied after `random_scene` has drawn a layout and its "textured"
look (today's: patterned floors, decals, random light and mild camera artefacts). It only
recolours materials and changes the light and camera artefacts, never geometry, so the
boxes and path flags of sample i are the same in every family and a held-out family
measures the look alone (leave-one-style-out):

- "textured": the look as drawn, untouched (the default; bit-identical to before families).
- "flat": untextured flat shading: one uniform floor colour, bare solids (no decals),
  saturated colours everywhere, no contact shadows or camera artefacts, little haze.
- "low_light": a dim, harsh scene: low gain and ambient light (lit and unlit faces differ a
  lot), strong vignetting and gradient, a contrast-stretching tone curve, dark far end.
- "degraded": the textured look through a bad camera: long motion blur, strong sensor
  noise and heavy JPEG compression, each beyond the range training scenes get.

The families draw their extra randomness from the generator `random_scene` used, after it
is done, so the "textured" stream is never disturbed.
"""

from __future__ import annotations

import colorsys
from collections.abc import Sequence
from dataclasses import replace
from typing import Literal, get_args

import numpy as np

from alpha_n_daemon.detection.training.synth_world import BGR, Door, Obstacle, SceneStyle, Wall

StyleFamily = Literal["textured", "flat", "low_light", "degraded"]
#: Every family the generator knows, the default first.
STYLE_FAMILIES: tuple[StyleFamily, ...] = get_args(StyleFamily)
DEFAULT_STYLE: StyleFamily = "textured"


def check_style_family(name: str) -> StyleFamily:
    """`name` as a `StyleFamily`, or a ValueError listing the known ones."""
    for family in STYLE_FAMILIES:
        if name == family:
            return family
    raise ValueError(f"unknown style family {name!r}; known: {', '.join(STYLE_FAMILIES)}")


def style_families(names: str | Sequence[str]) -> tuple[StyleFamily, ...]:
    """Families from a comma-separated string or a sequence, in order, without repeats."""
    items = names.split(",") if isinstance(names, str) else list(names)
    out: list[StyleFamily] = []
    for raw in items:
        family = check_style_family(raw.strip())
        if family not in out:
            out.append(family)
    if not out:
        raise ValueError("no style family given")
    return tuple(out)


# ----------------------------------------------------------------------------- colours


def saturated_colour(rng: np.random.Generator, value: tuple[float, float] = (0.45, 0.95),
                     saturation: tuple[float, float] = (0.65, 1.0)) -> BGR:
    """A random strongly coloured BGR triple (any hue)."""
    r, g, b = colorsys.hsv_to_rgb(float(rng.random()), float(rng.uniform(*saturation)),
                                  float(rng.uniform(*value)))
    return (int(round(255 * b)), int(round(255 * g)), int(round(255 * r)))


def _grey_ish(rng: np.random.Generator, lo: int, hi: int) -> BGR:
    b, g, r = (int(v) for v in rng.integers(lo, hi, 3))
    return (b, g, r)


def _saturated_door(rng: np.random.Generator, door: Door) -> Door:
    return replace(door, colour=saturated_colour(rng), frame_colour=saturated_colour(rng),
                   handle_colour=saturated_colour(rng))


def _saturated_walls(rng: np.random.Generator, walls: Sequence[Wall]) -> list[Wall]:
    # One wall colour per scene, as the layouts have; the baseboard a second colour or none.
    colour = saturated_colour(rng, value=(0.55, 0.95))
    base = saturated_colour(rng) if rng.random() < 0.5 else None
    return [replace(w, colour=colour, baseboard_colour=base,
                    doors=tuple(_saturated_door(rng, d) for d in w.doors)) for w in walls]


# ----------------------------------------------------------------------------- families


def _flat(rng: np.random.Generator, walls: Sequence[Wall], obstacles: Sequence[Obstacle],
          style: SceneStyle) -> tuple[list[Wall], list[Obstacle], SceneStyle]:
    floor = saturated_colour(rng)
    flat = replace(
        SceneStyle(),  # neutral camera: no blur, noise, JPEG, vignetting or colour cast
        floor="flat", floor_colour=floor, floor_colour2=floor,
        ceiling_colour=saturated_colour(rng, value=(0.7, 1.0), saturation=(0.2, 0.6)),
        far_colour=saturated_colour(rng, value=(0.15, 0.4)),
        light_dir=style.light_dir, ambient=float(rng.uniform(0.5, 0.75)),
        fog_distance_m=60.0,  # haze would grade the flat colours with distance
        contact_shadow=0.0, decals=False,
    )
    recoloured = [replace(o, paint=saturated_colour(rng)) for o in obstacles]
    return _saturated_walls(rng, walls), recoloured, flat


def _low_light(rng: np.random.Generator, walls: Sequence[Wall], obstacles: Sequence[Obstacle],
               style: SceneStyle) -> tuple[list[Wall], list[Obstacle], SceneStyle]:
    dark = replace(
        style,
        ambient=float(rng.uniform(0.08, 0.25)),  # faces turned from the light go dark
        gain=float(rng.uniform(0.6, 0.85)),
        gradient=float(rng.choice([-1.0, 1.0]) * rng.uniform(0.25, 0.45)),
        vignetting=float(rng.uniform(0.35, 0.6)),
        gamma=float(rng.uniform(1.3, 1.7)),  # crushes shadows, keeps highlights: contrast
        far_colour=_grey_ish(rng, 5, 25),
        ceiling_colour=_grey_ish(rng, 50, 100),
        fog_distance_m=float(rng.uniform(6.0, 12.0)),  # the far end sinks into the dark
        contact_shadow=float(rng.uniform(0.6, 0.9)),
    )
    return list(walls), list(obstacles), dark


def _degraded(rng: np.random.Generator, walls: Sequence[Wall], obstacles: Sequence[Obstacle],
              style: SceneStyle) -> tuple[list[Wall], list[Obstacle], SceneStyle]:
    # Training scenes get blur up to 7 px, noise up to 8 grey levels and JPEG 35-92;
    # this family starts where they stop.
    bad = replace(
        style,
        motion_blur_px=float(rng.uniform(7.0, 14.0)),
        noise_sigma=float(rng.uniform(10.0, 20.0)),
        jpeg_quality=int(rng.integers(10, 30)),
    )
    return list(walls), list(obstacles), bad


_RECIPES = {"flat": _flat, "low_light": _low_light, "degraded": _degraded}


def apply_style_family(
    family: StyleFamily,
    rng: np.random.Generator,
    walls: Sequence[Wall],
    obstacles: Sequence[Obstacle],
    style: SceneStyle,
) -> tuple[list[Wall], list[Obstacle], SceneStyle]:
    """Restyle a drawn scene into `family` (same geometry). "textured" returns it as is
    and draws nothing from `rng`."""
    if family == "textured":
        return list(walls), list(obstacles), style
    recipe = _RECIPES.get(family)
    if recipe is None:
        check_style_family(family)  # raises with the known names
        raise AssertionError(family)  # a family without a recipe: a bug here
    return recipe(rng, walls, obstacles, style)
