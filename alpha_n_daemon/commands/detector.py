"""`alpha-n detector train | evaluate | detect`: the obstacle detector's tools (paper §5).

- `train`: SGD on synthetic scenes (default, `--synthetic N --seed S`) or labelled images
  (`--voc DIR`, `--coco JSON --images DIR`), validation each epoch, early stopping,
  checkpoints and resume, the Fig. 3 curves; `--model-out` copies the best model out.
- `evaluate`: mAP@0.5 and per-class AP, Table 2's 2-fold table, Fig. 4's path-blocked
  summary, PR and ROC PNGs (`--plots DIR`); `--json` prints the same numbers as JSON.
  `--styles flat,low_light,degraded,plain` adds the leave-one-style-out protocol: each
  style family's own held-out set, reported separately ("plain": the independent drawer
  of detection/training/plain_scenes.py); `train --train-styles` picks the families trained
  on.
- `detect`: run the configured model on image files; `--out` writes annotated images. An
  image it cannot run (missing, not an image, a shape beyond model.MAX_ASPECT_RATIO or
  under model.MIN_IMAGE_SIDE) is named on stderr with why and in `--json`'s "errors"; the
  others are reported as usual, and the exit status is then 2.

A weights file that is not a usable checkpoint (`--weights`, `--init-weights`, `[detector]
weights`), or a `--score-threshold` outside [0, 1], is a one-line error and exit 2, before
anything runs.

The model architecture and thresholds come from the config's `[detector]` section (its
defaults describe the shipped model); the camera geometry from `[camera]`, the robot's path
half width from `[robot] radius_m` + 0.05 m.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import stat
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from alpha_n_daemon import exit_codes
from alpha_n_daemon.commands import CommandError, load_config_or_exit
from alpha_n_daemon.config import RobotConfig
from alpha_n_daemon.detection.config import DetectorConfig
from alpha_n_daemon.detection.threads import set_torch_threads
from alpha_n_daemon.perception.camera_section import FREE_SPACE_MODES, CameraSection

if TYPE_CHECKING:
    from alpha_n_daemon.detection.training.datasets import UnknownPolicy

#: lateral margin added to the robot's radius for "in the path" (metres)
PATH_MARGIN_M = 0.05
DEFAULT_PATH_LENGTH_M = 3.0
#: style families: the generator's (trainable; synth_styles.STYLE_FAMILIES and
#: DEFAULT_STYLE), and for evaluation also the independent drawer's ("plain" is
#: plain_scenes.PLAIN_STYLE). Spelled out here, not imported: every command's parser is
#: built for `alpha-n run` too, which must not load the generator (nor OpenCV for --help);
#: tests/test_detector_styles_cli.py checks they agree.
GENERATOR_STYLES: tuple[str, ...] = ("textured", "flat", "low_light", "degraded")
DEFAULT_STYLE = "textured"
PLAIN_STYLE = "plain"
EVAL_STYLES: tuple[str, ...] = (*GENERATOR_STYLES, PLAIN_STYLE)


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("detector", help="train, evaluate or run the obstacle detector")
    dsub = parser.add_subparsers(dest="detector_command", required=True, metavar="ACTION")
    _register_train(dsub)
    _register_evaluate(dsub)
    _register_detect(dsub)


# ---------------------------------------------------------------------------- shared options
def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", "-c", default=None, metavar="FILE",
                   help="TOML config ([detector], [camera], [robot]); default: built-in defaults")


def _add_data(p: argparse.ArgumentParser, default_n: int, default_seed: int) -> None:
    g = p.add_argument_group("data (one source; synthetic by default)")
    g.add_argument("--synthetic", type=int, default=None, metavar="N",
                   help=f"render N synthetic scenes (default {default_n})")
    g.add_argument("--seed", type=int, default=default_seed,
                   help=f"synthetic scene seed (default {default_seed})")
    g.add_argument("--voc", metavar="DIR", help="Pascal VOC folder")
    g.add_argument("--coco", metavar="JSON", help="COCO instances file")
    g.add_argument("--images", metavar="DIR", help="image folder of --coco")
    g.add_argument("--skip-unknown", action="store_true",
                   help="drop objects of classes the detector does not know (default: error)")
    p.set_defaults(default_n=default_n)


def score_threshold(text: str) -> float:
    """argparse type of --score-threshold: a number in [0, 1] (nan and inf are not)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1], got {text!r}") from None
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text!r}")
    return value


def _add_score_threshold(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--score-threshold", type=score_threshold, default=None, metavar="P",
                   help=help)


def _add_path(p: argparse.ArgumentParser) -> None:
    p.add_argument("--path-half-width", type=float, default=None, metavar="M",
                   help="half width of the path rectangle (default: robot radius + 0.05 m)")
    p.add_argument("--path-length", type=float, default=DEFAULT_PATH_LENGTH_M, metavar="M",
                   help=f"length of the path rectangle ahead (default {DEFAULT_PATH_LENGTH_M})")


@dataclass(frozen=True)
class _Settings:
    """The config sections these tools use (a full daemon config also needs a map)."""

    detector: DetectorConfig
    camera: CameraSection
    robot: RobotConfig


def _load_cfg(path: str | None) -> _Settings:
    if path is None:
        return _Settings(DetectorConfig(), CameraSection(), RobotConfig())
    cfg = load_config_or_exit(path)
    return _Settings(cfg.detector, cfg.camera, cfg.robot)


def _path_geometry(args: argparse.Namespace, cfg: _Settings) -> Any:
    from alpha_n_daemon.detection.training.evaluate import PathGeometry

    half = args.path_half_width
    if half is None:
        half = cfg.robot.radius_m + PATH_MARGIN_M
    try:
        return PathGeometry(half, args.path_length)
    except ValueError as exc:
        raise CommandError(str(exc)) from None


def _camera(cfg: _Settings) -> Any:
    from alpha_n_daemon.detection.camera_model import CameraModel

    return CameraModel(cfg.camera)


def _synthetic(n: int, seed: int, cfg: _Settings, path: Any, classes: Sequence[str],
               styles: Sequence[str] = (DEFAULT_STYLE,), camera_jitter: bool = False) -> Any:
    """Synthetic scenes of `classes` (the model's), rendered with the configured camera and
    path rectangle, so their `path_blocked` flags mean what the evaluated decision tests;
    `styles`: the generator's style families, cycled over the samples; `camera_jitter`:
    each scene's camera height and pitch drawn at random (training)."""
    from alpha_n_daemon.detection.training.synth import (
        RENDERABLE_CLASSES,
        CameraJitter,
        SyntheticDataset,
    )
    from alpha_n_daemon.detection.training.synth_styles import style_families

    bad = [c for c in classes if c not in RENDERABLE_CLASSES]
    if bad:
        raise CommandError(
            f"[detector] classes {bad} cannot be rendered synthetically; use --voc/--coco "
            f"or choose from {', '.join(RENDERABLE_CLASSES)}"
        )
    cam = _camera(cfg)
    return SyntheticDataset(
        n, seed, classes, (cam.width, cam.height), cam,
        path_half_width_m=path.half_width_m, path_length_m=path.length_m,
        style=style_families(styles),
        camera_jitter=CameraJitter() if camera_jitter else None,
    )


def _family_set(family: str, n: int, seed: int, cfg: _Settings, path: Any,
                classes: Sequence[str]) -> Any:
    """The held-out set of one style family: the generator's, or the independent drawer's
    for "plain" (same camera, path rectangle and classes)."""
    if family != PLAIN_STYLE:
        return _synthetic(n, seed, cfg, path, classes, (family,))
    from alpha_n_daemon.detection.training.plain_scenes import PlainSceneDataset

    cam = _camera(cfg)
    try:
        return PlainSceneDataset(n, seed, classes, (cam.width, cam.height), cam,
                                 path_half_width_m=path.half_width_m,
                                 path_length_m=path.length_m)
    except ValueError as exc:
        raise CommandError(f"--styles plain: {exc}") from None


def _parse_families(text: str, allowed: Sequence[str], option: str) -> tuple[str, ...]:
    """Comma-separated family names, checked against `allowed`, in order, no repeats
    ("all": every allowed family)."""
    names = list(allowed) if text.strip() == "all" else [t.strip() for t in text.split(",")]
    out: list[str] = []
    for name in names:
        if name not in allowed:
            raise CommandError(f"{option}: unknown style family {name!r}; choose from "
                               f"{', '.join(allowed)} (comma-separated) or 'all'")
        if name not in out:
            out.append(name)
    if not out:
        raise CommandError(f"{option}: no style family given")
    return tuple(out)


def _unknown_policy(args: argparse.Namespace) -> UnknownPolicy:
    """What to do with annotations of classes not listed (--skip-unknown)."""
    return "skip" if args.skip_unknown else "error"


def _real_samples(args: argparse.Namespace, classes: Sequence[str]) -> list[Any] | None:
    """Samples of `classes` from --voc / --coco, or None when neither was given."""
    from alpha_n_daemon.detection.training.datasets import DatasetError, load_coco, load_voc

    if args.voc and args.coco:
        raise CommandError("give one of --voc and --coco, not both")
    if args.synthetic is not None and (args.voc or args.coco):
        raise CommandError("--synthetic cannot be combined with --voc/--coco")
    unknown = _unknown_policy(args)
    try:
        if args.voc:
            return load_voc(args.voc, classes=classes, unknown=unknown)
        if args.coco:
            return load_coco(args.coco, args.images, classes=classes, unknown=unknown)
    except DatasetError as exc:
        raise CommandError(str(exc)) from None
    if args.images:
        raise CommandError("--images needs --coco")
    return None


# ---------------------------------------------------------------------------- train
def _register_train(dsub: argparse._SubParsersAction) -> None:
    p = dsub.add_parser("train", help="train the detector (SGD, early stopping)")
    _add_config(p)
    _add_data(p, default_n=2000, default_seed=0)
    p.add_argument("--val", type=int, default=300, metavar="N",
                   help="synthetic validation scenes, seed SEED + 1 (default 300)")
    p.add_argument("--val-fraction", type=float, default=0.1,
                   help="share of --voc/--coco images held out for validation (default 0.1)")
    p.add_argument("--out", default="runs/detector", metavar="DIR",
                   help="checkpoints and curves (default runs/detector)")
    p.add_argument("--model-out", metavar="FILE", help="copy the best model here at the end")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--init-weights", metavar="FILE",
                   help="start from this trained model (its architecture and weights) with a "
                        "new schedule: fine-tuning, or a warm restart of a finished run")
    p.add_argument("--epochs", type=int, default=30, help="at most this many (default 30)")
    p.add_argument("--steps-per-epoch", type=int, default=None,
                   help="SGD steps between validations (default: one pass over the data)")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--lr", type=float, default=0.0075, help="learning rate (paper: 0.0075)")
    p.add_argument("--momentum", type=float, default=0.9)
    p.add_argument("--weight-decay", type=float, default=5e-4)
    p.add_argument("--warmup-steps", type=int, default=200)
    p.add_argument("--schedule", choices=["cosine", "constant"], default="cosine")
    p.add_argument("--monitor", choices=["map50", "accuracy"], default="map50",
                   help="validation metric for the best epoch and early stopping")
    p.add_argument("--patience", type=int, default=3,
                   help="epochs without improvement before stopping (default 3)")
    p.add_argument("--min-delta", type=float, default=0.002,
                   help="smallest change that counts as an improvement (default 0.002)")
    p.add_argument("--no-flip", action="store_true", help="no horizontal-flip augmentation")
    p.add_argument("--train-styles", default=None, metavar="FAMILIES",
                   help="style families of the synthetic training and validation scenes, "
                        f"comma-separated from {', '.join(GENERATOR_STYLES)} (default "
                        f"{DEFAULT_STYLE}); leave one out to evaluate it as unseen")
    p.add_argument("--camera-jitter", action="store_true",
                   help="draw each synthetic training and validation scene's camera height "
                        "(0.10-0.35 m) and pitch (0-15 degrees) at random instead of the "
                        "configured mounting")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop cleanly after this much wall time")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: [detector] torch_threads)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    _add_path(p)
    p.set_defaults(handler=run_train)


def run_train(args: argparse.Namespace) -> int:
    if args.init_weights and args.resume:
        raise CommandError("--init-weights and --resume exclude each other: --resume "
                           "continues OUT/last.pt with its own schedule")
    cfg = _load_cfg(args.config)
    set_torch_threads(args.threads or cfg.detector.torch_threads)
    from alpha_n_daemon.detection.model import CheckpointError, FasterRCNN, load_model
    from alpha_n_daemon.detection.training.train import Trainer, TrainOptions, prepare_samples

    path = _path_geometry(args, cfg)
    initial = None
    if args.init_weights:
        try:
            initial = load_model(args.init_weights)[0]
        except CheckpointError as exc:
            raise CommandError(f"--init-weights: {exc}") from None
        initial.train()
        dcfg = initial.cfg
    else:
        # Training starts from a fresh network: the configured `weights` are what we replace.
        dcfg = cfg.detector.model_copy(update={"weights": None})
    progress = not args.quiet
    t_start = time.monotonic()
    real = _real_samples(args, dcfg.classes)
    unknown = _unknown_policy(args)
    if real is not None and args.train_styles is not None:
        raise CommandError("--train-styles applies to synthetic scenes, not --voc/--coco")
    if real is not None and args.camera_jitter:
        raise CommandError("--camera-jitter applies to synthetic scenes, not --voc/--coco")
    if real is None:
        n = args.synthetic if args.synthetic is not None else args.default_n
        if n < 1 or args.val < 1:
            raise CommandError("--synthetic and --val must be >= 1")
        styles = _parse_families(args.train_styles or DEFAULT_STYLE, GENERATOR_STYLES,
                                 "--train-styles")
        # Validation draws on the same families: a held-out family stays unseen until
        # `evaluate --styles` measures it.
        jitter = args.camera_jitter
        train_ds = _synthetic(n, args.seed, cfg, path, dcfg.classes, styles, jitter)
        val_ds = _synthetic(args.val, args.seed + 1, cfg, path, dcfg.classes, styles, jitter)
        train_set = prepare_samples(train_ds, dcfg, progress=progress, desc="rendering train",
                                    total=len(train_ds))
        val_set = prepare_samples(val_ds, dcfg, progress=progress, desc="rendering val",
                                  total=len(val_ds))
        data = {"source": "synthetic", "n_train": n, "seed": args.seed,
                "n_val": args.val, "val_seed": args.seed + 1, "styles": list(styles),
                "camera_jitter": None if train_ds.camera_jitter is None
                else {"height_m": list(train_ds.camera_jitter.height_m),
                      "pitch_deg": list(train_ds.camera_jitter.pitch_deg)}}
    else:
        if not 0 < args.val_fraction < 1:
            raise CommandError("--val-fraction must be between 0 and 1")
        order = np.random.default_rng(args.seed).permutation(len(real))
        n_val = max(1, round(len(real) * args.val_fraction))
        if len(real) - n_val < 1:
            raise CommandError(f"only {len(real)} images: too few to hold out a validation set")
        samples = prepare_samples([real[i] for i in order], dcfg, unknown=unknown,
                                  progress=progress, desc="loading", total=len(real))
        val_set, train_set = samples[:n_val], samples[n_val:]
        data = {"source": args.voc or args.coco, "n_train": len(train_set),
                "n_val": len(val_set), "split_seed": args.seed}
    if args.init_weights:
        data["init_weights"] = str(args.init_weights)
    if real is None:
        # Everything the weights have seen, so `evaluate` can tell unseen families apart.
        before = _checkpoint_styles(args.init_weights) if args.init_weights else ()
        data["seen_styles"] = [f for f in GENERATOR_STYLES if f in (*(before or ()), *styles)]
    try:
        options = TrainOptions(
            epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, momentum=args.momentum,
            weight_decay=args.weight_decay, warmup_steps=args.warmup_steps,
            lr_schedule=args.schedule, steps_per_epoch=args.steps_per_epoch,
            flip=not args.no_flip, monitor=args.monitor, patience=args.patience,
            min_delta=args.min_delta, max_minutes=args.max_minutes, seed=args.seed,
        )
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    print(f"data ready in {time.monotonic() - t_start:.0f}s: {len(train_set)} train, "
          f"{len(val_set)} validation images", file=sys.stderr)
    model = initial if initial is not None else FasterRCNN(dcfg)
    trainer = Trainer(
        model, train_set, val_set, options, args.out, camera=_camera(cfg), path=path,
        progress=progress, log=lambda line: print(line, file=sys.stderr, flush=True),
        metadata={"data": data, "path_half_width_m": path.half_width_m,
                  "path_length_m": path.length_m},
    )
    try:
        result = trainer.run(resume=args.resume)
    except (FileNotFoundError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    print(f"stopped ({result.stop_reason}) after {len(result.history)} epochs, "
          f"{result.seconds / 60:.1f} min; best epoch {result.best_epoch} "
          f"({args.monitor} {result.best_metric:.4f})")
    print(f"best model: {result.best_path}")
    if result.curve_path is not None:
        print(f"training curves: {result.curve_path}")
    if args.model_out:
        dest = Path(args.model_out)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(result.best_path, dest)
        load_model(dest)  # the copy must load as a model
        print(f"copied to {dest} ({dest.stat().st_size / 1e6:.2f} MB)")
    print(f"total time {(time.monotonic() - t_start) / 60:.1f} min")
    return 0


# ---------------------------------------------------------------------------- evaluate
def _register_evaluate(dsub: argparse._SubParsersAction) -> None:
    p = dsub.add_parser("evaluate", help="mAP, Table 2 folds and path-blocked ROC on held-out data")
    _add_config(p)
    _add_data(p, default_n=500, default_seed=1000)
    p.add_argument("--weights", metavar="FILE",
                   help="checkpoint to evaluate (default: the config's, i.e. the shipped model)")
    _add_score_threshold(p, "operating threshold in [0, 1] (default: [detector] "
                            "score_threshold)")
    p.add_argument("--plots", metavar="DIR", help="write pr_curves.png and roc.png here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--threads", type=int, default=None)
    g = p.add_argument_group("style families (leave-one-style-out)")
    g.add_argument("--styles", default=None, metavar="FAMILIES",
                   help="also evaluate these style families' own held-out sets, "
                        f"comma-separated from {', '.join(EVAL_STYLES)} or 'all' "
                        f"({PLAIN_STYLE}: the independent scene drawer)")
    g.add_argument("--style-images", type=int, default=None, metavar="N",
                   help="images per style family (default: as many as the in-domain set)")
    g.add_argument("--style-seed", type=int, default=None, metavar="S",
                   help="seed of the style families' scenes (default: --seed, so the "
                        "generator's families show the in-domain set's layouts)")
    p.add_argument("--free-space", choices=FREE_SPACE_MODES, default=None, metavar="MODE",
                   help="also the robot's own verdict: the detector fused with the "
                        "free-space check, as [camera] free_space = MODE fuses them "
                        f"({', '.join(FREE_SPACE_MODES)}; default: the config's); off: the "
                        "detector alone")
    _add_path(p)
    p.set_defaults(handler=run_evaluate)


#: detections kept for the PR/ROC curves, below any sensible operating threshold
CURVE_SCORE_FLOOR = 0.05


def _model_from(cfg: _Settings, weights: str | None, from_config_file: bool) -> Any:
    """The model to run: `--weights` with its own architecture when no config file was
    given, else the config's `[detector]` (with `--weights` replacing its `weights`). A file
    that is not a usable checkpoint is a CommandError naming the option (or config key) and
    the file."""
    from alpha_n_daemon.detection.model import CheckpointError, build_model, load_model

    option = "--weights" if weights is not None else "[detector] weights"
    try:
        if weights is not None and not from_config_file:
            return load_model(weights)[0]
        dcfg = cfg.detector
        if weights is not None:
            dcfg = dcfg.model_copy(update={"weights": weights})
        if dcfg.weights is None:
            raise CommandError("[detector] weights is not set: nothing trained to run "
                               "(give --weights FILE)")
        return build_model(dcfg)
    except CheckpointError as exc:
        raise CommandError(f"{option}: {exc}") from None


def _checkpoint_styles(path: str | Path | None) -> tuple[str, ...] | None:
    """The style families a checkpoint's training scenes came from, over its whole lineage
    (`--init-weights` included): as recorded, "textured" for synthetic training from before
    style families, None when it was trained on real images or says nothing."""
    from alpha_n_daemon.detection.model import load_checkpoint

    if path is None:
        return None
    try:
        extra = load_checkpoint(path)[2]
    except (FileNotFoundError, ValueError):
        return None
    data = extra.get("data")
    if not isinstance(data, dict) or data.get("source") != "synthetic":
        return None
    styles = data.get("seen_styles") or data.get("styles") or [DEFAULT_STYLE]
    return tuple(str(x) for x in styles) if isinstance(styles, list) else None


def _model_styles(cfg: _Settings, weights: str | None) -> tuple[str, ...] | None:
    """`_checkpoint_styles` of the model `_model_from` runs."""
    from alpha_n_daemon.detection.model import resolve_weights

    return _checkpoint_styles(resolve_weights(weights if weights is not None
                                              else cfg.detector.weights))


def run_evaluate(args: argparse.Namespace) -> int:
    cfg = _load_cfg(args.config)
    set_torch_threads(args.threads or cfg.detector.torch_threads)
    from alpha_n_daemon.detection.training.evaluate import (
        EvaluationReport,
        FamilyResult,
        evaluate_records,
        format_family_table,
        format_report,
    )
    from alpha_n_daemon.detection.training.evaluate_fused import (
        FreeSpaceVerdicts,
        format_fused,
        fused_summaries,
    )
    from alpha_n_daemon.detection.training.train import predict_records, prepare_samples

    path = _path_geometry(args, cfg)
    model = _model_from(cfg, args.weights, args.config is not None)
    dcfg = model.cfg
    # (--score-threshold was checked when parsed, [detector] score_threshold by the config)
    threshold = dcfg.score_threshold if args.score_threshold is None else args.score_threshold
    families = () if args.styles is None else _parse_families(args.styles, EVAL_STYLES,
                                                                "--styles")
    seen = _model_styles(cfg, args.weights)
    # The in-domain set looks like what the model was trained on.
    in_domain = tuple(f for f in GENERATOR_STYLES if f in (seen or ())) or (DEFAULT_STYLE,)
    real = _real_samples(args, dcfg.classes)
    if real is None:
        n = args.synthetic if args.synthetic is not None else args.default_n
        if n < 1:
            raise CommandError("--synthetic must be >= 1")
        source: Any = _synthetic(n, args.seed, cfg, path, dcfg.classes, in_domain)
        total = n
    else:
        source, total = real, len(real)
    style_n = args.style_images if args.style_images is not None else total
    if families and style_n < 1:
        raise CommandError("--style-images must be >= 1")
    style_seed = args.seed if args.style_seed is None else args.style_seed
    unknown = _unknown_policy(args)
    camera = _camera(cfg)
    fusion = cfg.camera.free_space if args.free_space is None else args.free_space
    fused: list[tuple[str, Any]] = []  # (set, its detector / free-space / fused summaries)

    def evaluate(data: Any, count: int, desc: str, name: str
                 ) -> tuple[EvaluationReport, float]:
        verdicts = None
        if fusion != "off":  # the free-space verdict of each image, as it goes by
            data = verdicts = FreeSpaceVerdicts(data, camera, path,
                                                cfg.camera.free_space_wall_margin_m)
        samples = prepare_samples(data, dcfg, unknown=unknown, progress=not args.json,
                                  desc=desc, total=count)
        t0 = time.monotonic()
        records = predict_records(model, samples, min(CURVE_SCORE_FLOOR, threshold))
        per_image = (time.monotonic() - t0) / max(1, len(records))
        if verdicts is not None and any(r.path_blocked is not None for r in records):
            fused.append((name, fused_summaries(records, verdicts.verdicts, camera, path,
                                                threshold, fusion)))
        return evaluate_records(records, dcfg.classes, camera, path, threshold), per_image

    in_domain_name = "in-domain" + (f" ({'+'.join(in_domain)})" if real is None else "")
    report, seconds = evaluate(source, total, "loading", in_domain_name)
    results = []
    for family in families:
        data = _family_set(family, style_n, style_seed, cfg, path, dcfg.classes)
        rep, sec = evaluate(data, style_n, f"rendering {family}", family)
        results.append(FamilyResult(family, style_seed, None if seen is None else family in seen,
                                    rep, sec))
    plots = {}
    if args.plots:
        from alpha_n_daemon.detection.training.plots import plot_pr_curves, plot_roc

        out = Path(args.plots)
        plots["pr_curves"] = str(plot_pr_curves(report.map_result, out / "pr_curves.png"))
        if report.path is not None:
            plots["roc"] = str(plot_roc(report.path_truth, report.path_score, report.path.auc,
                                        out / "roc.png"))
    if args.json:
        d = report.as_dict()
        d["plots"] = plots
        d["seconds_per_image"] = seconds
        d["in_domain_styles"] = list(in_domain) if real is None else None
        d["trained_styles"] = None if seen is None else list(seen)
        d["style_families"] = {r.style: r.as_dict() for r in results}
        d["robot_verdict"] = {"fusion": fusion, "sets": {
            name: {s.source: s.as_dict() for s in summaries} for name, summaries in fused}}
        print(json.dumps(_finite(d)))
        return 0
    print(format_report(report))
    print(f"\n{seconds * 1000:.1f} ms per image (inference)")
    if results:
        own = FamilyResult(in_domain_name, args.seed, True if real is None else None, report,
                           seconds)
        trained = "unknown" if seen is None else ", ".join(seen)
        print(f"\nstyle families, each its own held-out set ({style_n} images, seed "
              f"{style_seed}; trained on: {trained}):")
        print(format_family_table([own, *results]))
    if fused:
        print(f"\npath blocked as the robot decides: the detector and the free-space check "
              f"fused ([camera] free_space = {fusion}; the check cold, short of the scene's "
              f"walls):")
        print(format_fused(fused))
    for name, p in plots.items():
        print(f"{name}: {p}")
    return 0


def _finite(obj: Any) -> Any:
    """NaN/inf -> None so the output is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


# ---------------------------------------------------------------------------- detect
def _register_detect(dsub: argparse._SubParsersAction) -> None:
    p = dsub.add_parser("detect", help="run the detector on image files")
    _add_config(p)
    p.add_argument("images", nargs="+", metavar="IMAGE")
    p.add_argument("--weights", metavar="FILE", help="checkpoint (default: the configured one)")
    _add_score_threshold(p, "report detections scoring at least this, in [0, 1] (default: "
                            "[detector] score_threshold)")
    p.add_argument("--out", metavar="PATH",
                   help="annotated image (one input) or folder (several inputs)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--threads", type=int, default=None)
    _add_path(p)
    p.set_defaults(handler=run_detect)


def run_detect(args: argparse.Namespace) -> int:
    """Every readable image is run and reported; each one that is not (missing, a directory,
    not an image, a shape the detector refuses) is named on stderr with why, and in --json's
    "errors". Any such image: exit 2 at the end, after the others' results."""
    cfg = _load_cfg(args.config)
    set_torch_threads(args.threads or cfg.detector.torch_threads)
    from alpha_n_daemon.detection.training.evaluate import (
        box_ground_footprint,
        path_blocked_decision,
        run_detector,
    )

    path = _path_geometry(args, cfg)
    if args.out:
        _check_out(args.out, len(args.images))
    model = _model_from(cfg, args.weights, args.config is not None)
    threshold = model.cfg.score_threshold if args.score_threshold is None \
        else args.score_threshold
    camera = _camera(cfg)
    results = []
    errors: list[dict[str, str]] = []
    for name in args.images:
        try:
            img = _read_image(name)
        except _BadImage as exc:
            errors.append({"image": name, "error": str(exc)})
            print(f"error: {name}: {exc}", file=sys.stderr)
            continue
        t0 = time.monotonic()
        boxes, scores, labels = run_detector(model, [img], threshold)[0]
        ms = (time.monotonic() - t0) * 1000
        h, w = img.shape[:2]
        cam = camera if (w, h) == (camera.width, camera.height) else camera.with_image_size(w, h)
        decision = path_blocked_decision(boxes, scores, cam, path, threshold)
        dets = []
        for b, s, lb, inside in zip(boxes, scores, labels, decision.in_path):
            fp = box_ground_footprint(b, cam)
            dets.append({
                "class": model.cfg.label_name(int(lb)), "score": float(s),
                "box": [round(float(v), 1) for v in b],
                "distance_m": None if fp is None else round(fp.distance_m, 3),
                "bearing_deg": None if fp is None else round(math.degrees(fp.bearing_rad), 1),
                "in_path": bool(inside),
            })
        results.append({"image": name, "width": w, "height": h, "detections": dets,
                        "path_blocked": decision.blocked, "ms": round(ms, 1), "_img": img})
    # where --out puts them depends on how many were asked for, not on how many could be read
    written = _write_annotated(args.out, results, len(args.images)) if args.out else []
    code = exit_codes.USAGE if errors else 0
    if errors:
        print(f"error: {len(errors)} of {len(args.images)} images could not be run",
              file=sys.stderr)
    if args.json:
        print(json.dumps({
            "score_threshold": threshold,
            "path": {"half_width_m": path.half_width_m, "length_m": path.length_m},
            "images": [{k: v for k, v in r.items() if k != "_img"} for r in results],
            "errors": errors,
            "written": written,
        }))
        return code
    for r in results:
        state = "BLOCKED" if r["path_blocked"] else "clear"
        print(f"{r['image']}: {len(r['detections'])} detections, path {state} ({r['ms']} ms)")
        for d in r["detections"]:
            where = ("beyond the horizon" if d["distance_m"] is None
                     else f"{d['distance_m']:.2f} m at {d['bearing_deg']:+.1f} deg")
            box = ", ".join(f"{v:.0f}" for v in d["box"])
            print(f"  {d['class']:<12} {d['score']:.3f}  box [{box}]  {where}"
                  f"{'  in path' if d['in_path'] else ''}")
    for p in written:
        print(f"wrote {p}")
    return code


class _BadImage(Exception):
    """An input of `detect` that cannot be run; the message says why (one line)."""


def _read_image(name: str) -> np.ndarray:
    """The BGR image; _BadImage when `detect` cannot run it: not there, a directory or other
    non-file, unreadable, not an image OpenCV decodes, or a shape outside the detector's
    limits (model.image_size_problem: MIN_IMAGE_SIDE, MAX_ASPECT_RATIO)."""
    import cv2

    from alpha_n_daemon.detection.model import image_size_problem

    try:
        info = os.stat(name)
        if stat.S_ISDIR(info.st_mode):
            raise _BadImage("cannot read image (it is a directory)")
        if not stat.S_ISREG(info.st_mode):  # a FIFO or a device: reading it could block
            raise _BadImage("cannot read image (not a regular file)")
        with open(name, "rb"):  # permissions: imread would only say "not an image"
            pass
    except FileNotFoundError:
        raise _BadImage("cannot read image (no such file)") from None
    except OSError as exc:
        raise _BadImage(f"cannot read image ({exc.strerror or exc})") from None
    except ValueError as exc:  # a NUL byte in the name
        raise _BadImage(f"cannot read image ({exc})") from None
    img = cv2.imread(name, cv2.IMREAD_COLOR)
    if img is None:
        raise _BadImage("cannot read image (not an image file OpenCV can decode)")
    problem = image_size_problem(img.shape[0], img.shape[1])
    if problem is not None:
        raise _BadImage(f"image refused ({problem})")
    return np.asarray(img)


def _single_out_file(out: str, n_inputs: int) -> bool:
    """Whether --out names one annotated image (one input, an image suffix), not a folder."""
    return n_inputs == 1 and Path(out).suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp")


def _check_out(out: str, n_inputs: int) -> None:
    dest = Path(out)
    if not _single_out_file(out, n_inputs) and dest.suffix and dest.exists() \
            and not dest.is_dir():
        raise CommandError(f"--out {dest}: several images need a folder, not a file")


def _write_annotated(out: str, results: Sequence[dict[str, Any]], n_inputs: int) -> list[str]:
    """Draw boxes (red: in the path, green: not) and the verdict; return the paths written.
    `out` is a file for one input image with an image suffix, else a folder."""
    import cv2

    dest = Path(out)
    if _single_out_file(out, n_inputs):
        targets = [dest]
    else:
        _check_out(out, n_inputs)
        if not results:
            return []
        dest.mkdir(parents=True, exist_ok=True)
        targets = [dest / (Path(r["image"]).stem + "_detections.png") for r in results]
    written = []
    for r, target in zip(results, targets):
        img = r["_img"].copy()
        for d in r["detections"]:
            x1, y1, x2, y2 = (int(round(v)) for v in d["box"])
            colour = (0, 0, 255) if d["in_path"] else (0, 200, 0)
            cv2.rectangle(img, (x1, y1), (max(x1, x2 - 1), max(y1, y2 - 1)), colour, 1)
            cv2.putText(img, f"{d['class']} {d['score']:.2f}", (x1 + 1, max(9, y1 + 9)),
                        cv2.FONT_HERSHEY_PLAIN, 0.7, colour, 1)
        verdict = "PATH BLOCKED" if r["path_blocked"] else "path clear"
        cv2.putText(img, verdict, (4, img.shape[0] - 6), cv2.FONT_HERSHEY_PLAIN, 0.9,
                    (0, 0, 255) if r["path_blocked"] else (0, 200, 0), 1)
        target.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(target), img):
            raise CommandError(f"{target}: could not write the annotated image")
        written.append(str(target))
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m alpha_n_daemon.commands.detector ACTION ...` = `alpha-n detector ACTION ...`."""
    parser = argparse.ArgumentParser(prog="alpha-n")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["detector", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.handler(args) or 0)
    except CommandError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.code


if __name__ == "__main__":
    sys.exit(main())
