"""Pictures of the floor and of a mission (`alpha-n plot-map`, `alpha-n plot-run`).

matplotlib's object API on the Agg canvas only (no pyplot: no global figure state, no
window, nothing to close): `map_plot` draws a FloorMap, `run_plot` a mission report on it.
"""
