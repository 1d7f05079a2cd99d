"""Path-blocked accuracy of the detector, the free-space check and their fusion, per style family.

For each family (the generator's `textured`, `flat`, `low_light`, `degraded`, the
independent `plain` drawer, and `hand`: the free-space tests' own painter) it draws `--n`
scenes of `--seed`, as `alpha-n detector evaluate` does (the default camera, the path
rectangle 3 m x +/-0.20 m from the robot's reference point), and decides "path blocked"
per image three ways:

- detector: the shipped model (`[detector]` defaults, `--weights`), some detection with
  score >= the score threshold whose ground footprint is in the path
  (`training.evaluate.path_blocked_decision`, the evaluation's own rule);
- free space: `detection.free_space.FreeSpaceChecker`, the corridor `--half-width` wide
  and the path's length long;
- fused, for every `[camera] free_space` mode (`perception.path_assessment.fuse_verdicts`,
  the daemon's own rule), from the two above ("only" is the free-space verdict itself).

The free-space check runs twice per image: cold (that frame alone, `online=False`) and
warm (the online model first learned from the same view without its obstacles: the floor
as the robot saw it before). Tables come for all images and for those with no wall
crossing the path rectangle (the path flag counts obstacles only; to the free-space check
a wall is where the floor stops, and the daemon leaves the map's walls out,
`perception.known_walls`).

    .venv/bin/python scripts/eval_free_space.py --families textured,flat --n 150 --seed 1000
        [--weights builtin] [--cache DIR] [--dump DIR] [--json OUT]

`--cache DIR` keeps the detector's boxes per image (the slow part) for re-runs;
`--dump DIR` writes the images each source gets wrong, with the free-space stop drawn.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.detection.config import DetectorConfig
from alpha_n_daemon.detection.free_space import FreeSpaceChecker
from alpha_n_daemon.detection.live_detector import load_configured_model
from alpha_n_daemon.detection.training.evaluate import (
    PathGeometry,
    box_ground_footprint,
    path_blocked_decision,
    run_detector,
)
from alpha_n_daemon.detection.training.plain_scenes import (
    PLAIN_STYLE,
    PlainSceneDataset,
    draw_plain_scene,
)
from alpha_n_daemon.detection.training.synth import SyntheticDataset
from alpha_n_daemon.detection.training.synth_geometry import to_robot
from alpha_n_daemon.detection.training.synth_render import render_view
from alpha_n_daemon.perception.camera_section import FREE_SPACE_MODES
from alpha_n_daemon.perception.path_assessment import Verdict, fuse_verdicts


class HandScenes:
    """The free-space tests' own corridor painter (tests/free_space_scenes.py: plain,
    gravel and tiled floors, lines across and along, soft shadows, plain boxes), scene i
    from `(seed, i)`: the development set the check was tuned on, with the hand-made
    tests. Its end wall stands 4 m or more ahead."""

    def __init__(self, n: int, seed: int, cam: CameraModel) -> None:
        from tests.free_space_scenes import random_scene

        self.n, self.seed, self.camera, self._draw = n, seed, cam, random_scene

    def frame(self, i: int) -> Any:
        image, blocked, _, _ = self._draw(np.random.default_rng([self.seed, i]), self.camera)
        return SimpleNamespace(image=image, path_blocked=blocked)

    def empty(self, i: int) -> np.ndarray:
        return self._draw(np.random.default_rng([self.seed, i]), self.camera, blocked=False)[0]


class EdgeBaseline:
    """The other classic cue, for comparison (`--method edges`): the floor is bare, so the
    lowest edge in each image column is where it stops (Horswill's Polly). Canny edges of
    the same shrunk frame, inside the same corridor, `min_width_px` adjacent columns, as
    the appearance check; no appearance model."""

    def __init__(self, camera: CameraConfig, half_width_m: float, range_m: float,
                 low: int = 40, high: int = 120) -> None:
        self.checker = FreeSpaceChecker(camera, half_width_m, range_m, online=False)
        self.low, self.high = low, high

    def check(self, image: np.ndarray) -> Verdict:
        import cv2

        c = self.checker
        geo = c._geometry_for(image.shape[1], image.shape[0])
        small = cv2.resize(image, (geo.width, geo.height), interpolation=cv2.INTER_AREA)
        edges = cv2.Canny(cv2.cvtColor(small, cv2.COLOR_BGR2GRAY), self.low, self.high) > 0
        edges[-2:] = False  # the image's own border
        hits = edges & geo.corridor
        rows = np.arange(geo.height)[:, None]
        lowest = np.where(hits, rows, -1).max(axis=0)
        dist = np.where(lowest >= 0, geo.row_forward[np.maximum(lowest, 0)], np.inf)
        width = c.params.min_width_px
        far = np.lib.stride_tricks.sliding_window_view(dist, width).max(axis=1)
        best = float(far.min())
        return Verdict(best <= c.range_m, best if best <= c.range_m else None)


def _dataset(family: str, n: int, seed: int, cam: CameraModel, path: PathGeometry) -> Any:
    if family == "hand":
        return HandScenes(n, seed, cam)
    if family == PLAIN_STYLE:
        return PlainSceneDataset(n, seed, camera=cam, path_half_width_m=path.half_width_m,
                                 path_length_m=path.length_m)
    return SyntheticDataset(n, seed, camera=cam, path_half_width_m=path.half_width_m,
                            path_length_m=path.length_m, style=family)


def wall_in_path(ds: Any, i: int, path: PathGeometry) -> bool:
    """Does a wall of generator scene i cross the path rectangle? (The path flag counts
    obstacles only; the free-space check sees a wall as the floor's end, rightly.) The
    plain drawer's end wall stands 5 m or more ahead: never."""
    if not isinstance(ds, SyntheticDataset):
        return False
    pose, walls, _, _ = ds.scene(i)
    for w in walls:
        a = np.array(to_robot(w.x1, w.y1, pose))
        b = np.array(to_robot(w.x2, w.y2, pose))
        t = np.linspace(0.0, 1.0, max(2, int(np.hypot(*(b - a)) / 0.01)))
        pts = a[None, :] + t[:, None] * (b - a)[None, :]
        inside = ((pts[:, 0] >= 0) & (pts[:, 0] <= path.length_m)
                  & (np.abs(pts[:, 1]) <= path.half_width_m))
        if inside.any():
            return True
    return False


def empty_view(ds: Any, i: int) -> np.ndarray:
    """Scene i drawn without its obstacles: the floor as the robot saw it before (the warm
    start of the online floor model)."""
    if isinstance(ds, HandScenes):
        return ds.empty(i)
    if isinstance(ds, PlainSceneDataset):
        return draw_plain_scene(replace(ds.scene(i), obstacles=()), ds.camera).image
    pose, walls, _, style = ds.scene(i)
    return render_view(ds.camera, pose, walls, [], style, ds._rng(i, 1),
                       **ds.render_kwargs).image


def _detections(model: Any, image: np.ndarray, cache: Path | None, key: str
                ) -> tuple[np.ndarray, np.ndarray]:
    if cache is not None:
        f = cache / f"{key}.npz"
        if f.exists():
            d = np.load(f)
            return d["boxes"], d["scores"]
    boxes, scores, _ = run_detector(model, [image])[0]
    if cache is not None:
        np.savez(cache / f"{key}.npz", boxes=boxes, scores=scores)
    return boxes, scores


def _detector_verdict(boxes: np.ndarray, scores: np.ndarray, cam: CameraModel,
                      path: PathGeometry, threshold: float) -> Verdict:
    d = path_blocked_decision(boxes, scores, cam, path, threshold)
    if not d.blocked:
        return Verdict(False, None)
    near = []
    for box, score, inside in zip(boxes, scores, d.in_path):
        fp = box_ground_footprint(box, cam)
        if inside and score >= threshold and fp is not None:
            near.append(fp.forward_m - cam.config.forward_offset_m)
    return Verdict(True, min(near) if near else 0.0)


def _summary(truth: np.ndarray, said: np.ndarray) -> dict[str, Any]:
    tp = int((truth & said).sum())
    tn = int((~truth & ~said).sum())
    return {"accuracy": round(100.0 * (tp + tn) / max(1, len(truth)), 1),
            "missed_blocked": int((truth & ~said).sum()),
            "false_alarms": int((~truth & said).sum())}


def _cell(s: dict[str, Any]) -> str:
    return f"{s['accuracy']:5.1f} {s['missed_blocked']:>2}/{s['false_alarms']:<2}"


#: "only" is the free-space check's own verdict: its column is "free space"
COLUMNS = ("detector", "free space", *(m for m in FREE_SPACE_MODES if m not in ("off", "only")))


def _table(rows: list[dict[str, Any]], start: str) -> dict[str, Any]:
    """Per-source and fused summaries of per-image rows (`start`: "cold" or "warm")."""
    t = np.array([r["truth"] for r in rows], bool)
    det = [Verdict(r["detector"][0], r["detector"][1]) for r in rows]
    fs = [Verdict(r[start][0], r[start][1]) for r in rows]
    out = {"detector": _summary(t, np.array([v.blocked for v in det], bool)),
           "free space": _summary(t, np.array([v.blocked for v in fs], bool))}
    for m in FREE_SPACE_MODES:
        if m not in ("off", "only"):
            out[m] = _summary(t, np.array([fuse_verdicts(m, d, f).blocked
                                           for d, f in zip(det, fs)], bool))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", default="textured,flat,low_light,degraded,plain")
    ap.add_argument("--n", type=int, default=150)
    ap.add_argument("--seed", type=int, default=424242)
    ap.add_argument("--weights", default="builtin")
    ap.add_argument("--half-width", type=float, default=0.20)
    ap.add_argument("--length", type=float, default=3.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--cache", type=Path)
    ap.add_argument("--dump", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--method", choices=("appearance", "edges"), default="appearance",
                    help="edges: the lowest-edge baseline instead of the appearance check "
                    "(cold only; warm repeats cold)")
    args = ap.parse_args(argv)

    cam = CameraModel(CameraConfig())
    path = PathGeometry(args.half_width, args.length)
    dcfg = DetectorConfig(torch_threads=args.threads, weights=args.weights)
    model = load_configured_model(dcfg)
    threshold = dcfg.score_threshold
    # the free-space corridor: the path rectangle, measured from the lens
    fs_range = args.length - cam.config.forward_offset_m
    if args.cache is not None:
        args.cache.mkdir(parents=True, exist_ok=True)
    per_image: dict[str, list[dict[str, Any]]] = {}
    fs_ms: list[float] = []
    for family in [f.strip() for f in args.families.split(",") if f.strip()]:
        ds = _dataset(family, args.n, args.seed, cam, path)
        rows = per_image[family] = []
        for i in range(args.n):
            frame = ds.frame(i)
            image = frame.image
            boxes, scores = _detections(model, image, args.cache,
                                        f"{family}-{args.seed}-{i:05d}")
            dv = _detector_verdict(boxes, scores, cam, path, threshold)
            # cold: this frame alone; warm: the floor model learned first from the same
            # view without its obstacles (what the online model has seen before)
            cold = FreeSpaceChecker(cam.config, path.half_width_m, fs_range, online=False)
            t0 = time.perf_counter()
            rc: Any = cold.check(image)
            fs_ms.append((time.perf_counter() - t0) * 1e3)
            warm = FreeSpaceChecker(cam.config, path.half_width_m, fs_range, online=True)
            warm.check(empty_view(ds, i))
            rw: Any = warm.check(image)
            if args.method == "edges":
                rc = rw = EdgeBaseline(cam.config, path.half_width_m, fs_range).check(image)
            rows.append({"i": i, "truth": bool(frame.path_blocked),
                         "wall_in_path": wall_in_path(ds, i, path),
                         "detector": [dv.blocked, dv.distance_m],
                         "cold": [rc.blocked, rc.distance_m],
                         "warm": [rw.blocked, rw.distance_m]})
            if args.dump is not None and (dv.blocked != rows[-1]["truth"]
                                          or rc.blocked != rows[-1]["truth"]):
                _dump(args.dump, family, i, image, frame.path_blocked, dv,
                      Verdict(rc.blocked, rc.distance_m), cam, boxes, scores, threshold)
        print(f"{family}: {len(rows)} images, {sum(r['truth'] for r in rows)} blocked, "
              f"{sum(r['wall_in_path'] for r in rows)} with a wall in the path", flush=True)
    results: dict[str, Any] = {}
    for subset in ("all", "no wall in the path"):
        for start in ("cold", "warm"):
            print(f"\n{subset}, free-space model {start} (cells: accuracy %, blocked scenes "
                  f"missed / false alarms; `only` = the free-space column)")
            print(f"{'family':<10}{'n':>4}{'blk':>4}" + "".join(f"{c:>14}" for c in COLUMNS))
            for family, rows in per_image.items():
                sel = [r for r in rows if subset == "all" or not r["wall_in_path"]]
                tab = _table(sel, start)
                results.setdefault(family, {}).setdefault(subset, {})[start] = tab
                print(f"{family:<10}{len(sel):>4}{sum(r['truth'] for r in sel):>4}"
                      + "".join(f"{_cell(tab[c]):>14}" for c in COLUMNS))
    print(f"\nfree-space check: median {np.median(fs_ms):.2f} ms per frame, p90 "
          f"{np.percentile(fs_ms, 90):.2f} ms (single cold frames incl. learning, one core)")
    if args.json is not None:
        args.json.write_text(json.dumps({"seed": args.seed, "n": args.n, "weights": args.weights,
                                         "path": [path.half_width_m, path.length_m],
                                         "results": results, "images": per_image}, indent=1))
    return 0


def _dump(out: Path, family: str, i: int, image: np.ndarray, truth: bool, dv: Verdict,
          fv: Verdict, cam: CameraModel, boxes: np.ndarray, scores: np.ndarray,
          threshold: float) -> None:
    import cv2

    out.mkdir(parents=True, exist_ok=True)
    img = image.copy()
    for b, s in zip(boxes, scores):
        if s >= threshold:
            x1, y1, x2, y2 = (int(round(v)) for v in b)
            cv2.rectangle(img, (x1, y1), (x2, y2), (0, 0, 255), 1)
    if fv.distance_m is not None:
        pt = cam.project_point(fv.distance_m + cam.config.forward_offset_m, 0.0, 0.0)
        if pt is not None:
            v = int(round(pt[1]))
            cv2.line(img, (0, v), (img.shape[1], v), (0, 255, 255), 1)
    tag = f"T{int(truth)}D{int(dv.blocked)}F{int(fv.blocked)}"
    cv2.imwrite(str(out / f"{family}-{i:04d}-{tag}.png"), img)


if __name__ == "__main__":
    raise SystemExit(main())
