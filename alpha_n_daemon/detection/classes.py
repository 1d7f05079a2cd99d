"""The detector's class vocabulary: the names a box can carry.

Defined here, on the inference side, so the live detector and the config know them without
the scene generator; the generator (`training.synth_world`) imports them from here to know
what it can draw.
"""

from __future__ import annotations

#: Obstacles: things standing on the floor that can block the path (the shipped model's
#: classes, `config.DEFAULT_CLASSES`).
OBSTACLE_CLASSES: tuple[str, ...] = ("box", "chair", "bin", "person_legs", "cone", "bag", "table")
#: Parts of the building rather than obstacles: doors, and the places where two walls meet at
#: an angle (the box covers 20 cm of each wall next to the corner).
DOOR_CLASS = "door"
CORNER_CLASS = "wall_corner"
#: The structure classes: never in the path; naming one in `[camera] not_obstacles` is never
#: a typo, even for a model trained without it.
STRUCTURE_CLASSES: tuple[str, ...] = (DOOR_CLASS, CORNER_CLASS)
#: Every class name the project knows (the synthetic generator can box all of them).
KNOWN_CLASSES: tuple[str, ...] = (*OBSTACLE_CLASSES, *STRUCTURE_CLASSES)
