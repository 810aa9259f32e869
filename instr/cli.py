"""`instr` command line: predict, render, train, eval. Bad input: one line on stderr, exit code 2."""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
from pathlib import Path

from instr.camera import CAMERA_PRESETS, Camera, CameraError
from instr.checkpoint import CheckpointError
from instr.image_io import ImageError
from instr.stios import StiosError

USER_ERRORS = (ImageError, CameraError, CheckpointError, StiosError, FileNotFoundError, IsADirectoryError,
               NotADirectoryError, PermissionError, ValueError)


def camera_arg(value: str | None, width: int, height: int) -> Camera:
    """A preset name or a camera YAML path, scaled to the image size."""
    if value is None:
        return Camera.preset("rc_visard", width, height)
    if value in CAMERA_PRESETS:
        return Camera.preset(value, width, height)
    return Camera.from_yaml(value).scaled(width, height)


def sizes_arg(text: str) -> list[tuple[int, int]]:
    """--extra-sizes HxW[,HxW...] or "none"; a malformed value is argparse's usage error (exit 2)."""
    if text.strip().lower() == "none":
        return []
    return [size_arg(t) for t in text.split(",") if t.strip()]


def size_arg(text: str) -> tuple[int, int]:
    """--input-size HxW; a malformed value is argparse's usage error (exit 2)."""
    from instr.model.presets import parse_size

    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


LAYER_HELP = ("decoder layer whose masks are read, 0-based, or 'mean': the matched mean of every layer's "
              "(default: the weights' own choice, else the last)")


def parse_layer(text: str) -> int | str:
    """--layer: a decoder layer index or "mean" (the layer ensemble, instr/read/layer_ensemble.py)."""
    from instr.read.layer_ensemble import ENSEMBLE

    if text.strip().lower() in ("mean", ENSEMBLE):
        return ENSEMBLE
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a layer index or 'mean', got {text!r}") from None
EXTRA_SIZES_HELP = ("further network inputs whose masks are averaged with --input-size's, queries matched "
                    "(a scale ensemble, one more network pass each), or 'none' (default: the weights' own; "
                    "the shipped lite reads 192x256,288x384 besides 240x320)")
MIRROR_HELP = ("also read the mirrored pair (both views flipped and swapped, one more network pass) into the "
               "masks, warped back with the disparity (default: the weights' own; the shipped lite does)")
REFINE_HELP = ("move each pixel's disparity to the best-matching right-view patch within a few pixels of the "
               "network's (instr/read/photometric.py; default: the weights' own; the shipped lite does)")
REFINE_MASKS_HELP = ("refine the masks with the small learned net the weights carry, from the refined disparity "
                     "(instr/read/mask_refiner.py; it runs with --refine; default: yes when the weights carry one, "
                     "as the shipped lite does)")
INPUT_SIZE_HELP = ("network input HxW, multiples of 16 (default: the weights' own, 240x320 for lite; "
                   "192x256 is lite's fast choice; the paper preset only runs at 480x640)")


def cmd_predict(args: argparse.Namespace) -> int:
    from instr.export import write_prediction
    from instr.image_io import read_image
    from instr.predictor import Predictor

    left, right = read_image(args.left), read_image(args.right)
    if left.shape != right.shape:
        raise ImageError(f"left is {left.shape[1]}x{left.shape[0]} but right is {right.shape[1]}x{right.shape[0]}")
    camera = camera_arg(args.camera, left.shape[1], left.shape[0])
    predictor = Predictor.load(args.weights, precision=args.precision, input_size=args.input_size,
                               layer=args.layer, extra_sizes=args.extra_sizes, mirror=args.mirror,
                               refine=args.refine, refine_masks=args.refine_masks)
    if args.max_disagreement is not None and not predictor.mirror:
        raise ValueError("--max-disagreement needs the mirrored pass: add --mirror (these weights do not read it)")
    predictor.set_stereo_pair(left, right, camera)
    pred = predictor.predict(score_threshold=args.score_threshold)
    points, colors = predictor.point_cloud(max_disagreement=args.max_disagreement)
    out = Path(args.out)
    files = write_prediction(out, Path(args.left).stem, pred, points, colors, predictor.disparity_disagreement(),
                             predictor.network_disparity() if predictor.refine is not None else None)
    if args.rerun:
        from instr.rerun_log import log_prediction_file

        log_prediction_file(args.rerun, predictor, pred)
    print(f"read: {predictor.read.describe()}")
    print(f"{len(pred.scores)} instances in {pred.latency_ms:.0f} ms; wrote {', '.join(p.name for p in files)} to {out}")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from instr.synth.generate import render_dataset, training_camera

    if args.random_cameras:  # a training set: one folder per random camera, as RenderedStream draws them
        fork = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        n = 0
        for c in range(args.random_cameras):
            camera = training_camera((args.seed, c), args.width, args.height, args.near_sensors)
            n += render_dataset(Path(args.out), camera, f"cam_{c:02d}", args.surfaces, args.frames_per_surface,
                                args.seed * 1000 + c, split=args.split, workers=args.workers, start_method=fork,
                                resume=args.resume)
        print(f"rendered {n} stereo pairs into {args.out} ({args.random_cameras} random cameras)")
        return 0
    if args.sensor in CAMERA_PRESETS:
        camera = Camera.preset(args.sensor, args.width, args.height)
        sensor = args.sensor
    else:
        camera = Camera.from_yaml(args.sensor).scaled(args.width, args.height)
        sensor = Path(args.sensor).stem
    # This process has not ray-cast anything, so its workers may be forked (no per-worker imports).
    fork = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    n = render_dataset(Path(args.out), camera, sensor, args.surfaces, args.frames_per_surface, args.seed,
                       split=args.split, workers=args.workers, start_method=fork, resume=args.resume)
    print(f"rendered {n} stereo pairs into {args.out}/{sensor}")
    return 0


def module_list(text: str) -> tuple[str, ...]:
    """"layer1,layer2" -> ("layer1", "layer2"); "" -> ()."""
    return tuple(n for n in text.split(",") if n)


def cmd_train(args: argparse.Namespace) -> int:
    from instr.train.loop import RECIPES, TrainOptions, train

    recipe = RECIPES.get(args.preset, RECIPES["paper"])  # explicit options win over the preset's recipe
    init = args.init or recipe["init"]
    freeze = recipe["freeze"] if args.freeze is None else module_list(args.freeze)
    opts = TrainOptions(out=Path(args.out), data=Path(args.data) if args.data else None, preset=args.preset,
                        input_size=args.input_size,
                        steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                        disp_weight=recipe["disp_weight"] if args.disp_weight is None else args.disp_weight,
                        workers=args.workers,
                        seed=args.seed, val_data=Path(args.val_data) if args.val_data else None,
                        val_every=args.val_every, save_every=args.save_every, save_minutes=args.save_minutes,
                        init=None if init == "none" else init,  # init_weights resolves a shipped name or a path
                        freeze=freeze,
                        freeze_bn=module_list(args.freeze_bn or ""),
                        backbone_lr_scale=recipe["backbone_lr_scale"] if args.backbone_lr_scale is None
                        else args.backbone_lr_scale,
                        ema=recipe["ema"] if args.ema is None else args.ema,
                        object_disp_weight=recipe["object_disp_weight"] if args.object_disp_weight is None
                        else args.object_disp_weight,
                        device=args.device, threads=args.threads)
    path = train(opts)
    print(f"checkpoint: {path}")
    return 0


def cmd_plot_log(args: argparse.Namespace) -> int:
    from instr.train.log import plot_log

    print(f"wrote {plot_log(args.csv, args.png, args.title)}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from instr.eval.evaluate import evaluate, format_table
    from instr.predictor import Predictor

    predictor = Predictor.load(args.weights, precision=args.precision, snap_edges=not args.no_snap,
                               input_size=args.input_size, layer=args.layer, extra_sizes=args.extra_sizes,
                               mirror=args.mirror, refine=args.refine, refine_masks=args.refine_masks)
    from instr.eval.baseline import PlaneBaseline

    res = evaluate(predictor, args.data, args.sensor, with_sgbm=not args.no_sgbm, limit=args.limit,
                   baseline=None if args.no_baseline else PlaneBaseline())
    print(format_table(res))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1))
    if args.rerun:
        from instr.rerun_log import log_eval_file

        log_eval_file(args.rerun, res)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """Strip a training checkpoint to weights + config (what assets/ ships): its moving average of
    the weights when the run kept one (``--raw``: the last step's)."""
    from instr.checkpoint import extract, safe_torch_load, save_checkpoint
    from instr.weights import load_model

    model, config, meta = load_model(args.checkpoint)
    raw = safe_torch_load(args.checkpoint)
    meta = {k: v for k, v in (extract(raw)[2] or {}).items() if k != "history"}
    meta["steps"] = int(raw.get("step", meta.get("steps", 0))) if isinstance(raw, dict) else 0
    ema = raw.get("ema") if isinstance(raw, dict) and not args.raw else None
    if ema is not None:  # the run's moving average of the weights is what it validated
        model.load_state_dict(ema["weights"])
        meta["ema"] = {"decay": float(ema["decay"]), "updates": int(ema["updates"])}
    if args.mask_layer is not None:
        from instr.read.settings import mask_layer

        config = {**config, "mask_layer": mask_layer(config, len(model.transformer.decoder.layers), args.mask_layer)}
    if args.mask_ensemble is not None:
        config = {**config, "mask_ensemble": args.mask_ensemble}
    if args.extra_sizes is not None:
        from instr.read.settings import resolve_extra_sizes

        config = {**config, "extra_sizes": [list(sz) for sz in resolve_extra_sizes(config, args.extra_sizes)]}
    if args.mirror is not None:
        config = {**config, "mirror_read": args.mirror}
    if args.refine is not None:
        from instr.read.photometric import RefineSettings

        config = {**config, "photometric_refine": RefineSettings().to_config() if args.refine else False}
    save_checkpoint(args.out, model, config, meta)
    from instr.read.settings import read_phrase

    layer = read_phrase(bool(config.get("mask_ensemble")), config.get("mask_layer"))
    if config.get("extra_sizes"):
        layer += ", also at " + ", ".join(f"{h}x{w}" for h, w in config["extra_sizes"])
    if config.get("mirror_read"):
        layer += ", also mirrored"
    if config.get("photometric_refine"):
        layer += ", disparity refined photometrically"
    print(f"wrote {args.out} ({meta['steps']} steps{', EMA weights' if ema is not None else ''}{layer})")
    return 0


def cmd_train_refiner(args: argparse.Namespace) -> int:
    from instr.train.refiner import train_into_checkpoint

    scores = train_into_checkpoint(args.weights, args.data.split(","), args.out, args.steps,
                                   Path(args.cache) if args.cache else None, args.seed,
                                   args.score.split(",") if args.score else None, args.log)
    for name, s in scores.items():
        print(f"{name}: mIoU / F1 {s['unrefined']['miou']:.1f} / {s['unrefined']['f1']:.1f} unrefined, "
              f"{s['refined']['miou']:.1f} / {s['refined']['f1']:.1f} refined")
    print(f"wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="instr", description="INSTR: unknown object segmentation from stereo images")
    sub = p.add_subparsers(dest="command", required=True)

    pr = sub.add_parser("predict", help="segment one stereo pair")
    pr.add_argument("left")
    pr.add_argument("right")
    pr.add_argument("--camera", help="rc_visard, zed, train or a camera.yaml (default rc_visard)")
    pr.add_argument("--weights", default="lite", help="lite (shipped) or a checkpoint path")
    pr.add_argument("--out", default="out")
    pr.add_argument("--score-threshold", type=float, default=0.5)
    pr.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "auto"])
    pr.add_argument("--input-size", type=size_arg, metavar="HxW", help=INPUT_SIZE_HELP)
    pr.add_argument("--extra-sizes", type=sizes_arg, metavar="HxW,...", help=EXTRA_SIZES_HELP)
    pr.add_argument("--mirror", action=argparse.BooleanOptionalAction, default=None, help=MIRROR_HELP)
    pr.add_argument("--refine", action=argparse.BooleanOptionalAction, default=None, help=REFINE_HELP)
    pr.add_argument("--refine-masks", action=argparse.BooleanOptionalAction, default=None, help=REFINE_MASKS_HELP)
    pr.add_argument("--layer", type=parse_layer, help=LAYER_HELP)
    pr.add_argument("--max-disagreement", type=float, metavar="PX",
                    help="leave out of the point cloud the pixels whose main and mirrored passes' disparities "
                         "disagree by more than PX, and those only the left view sees (needs the mirrored pass)")
    pr.add_argument("--rerun", metavar="FILE.rrd", help="also log the prediction to a rerun recording")
    pr.set_defaults(func=cmd_predict)

    rd = sub.add_parser("render", help="render synthetic table-top stereo scenes in the STIOS layout")
    rd.add_argument("--out", required=True)
    rd.add_argument("--sensor", default="rc_visard", help="rc_visard, zed or a camera.yaml")
    rd.add_argument("--surfaces", type=int, default=2)
    rd.add_argument("--frames-per-surface", type=int, default=12)
    rd.add_argument("--seed", type=int, default=0)
    rd.add_argument("--width", type=int, default=640)
    rd.add_argument("--height", type=int, default=480)
    rd.add_argument("--split", default="train", choices=["train", "val", "domain2", "train2"],
                    help="val draws held-out families; domain2 is the second held-out domain; train2 is "
                    "train with more shape and texture variety (model card)")
    rd.add_argument("--workers", type=int, default=2)
    rd.add_argument("--resume", action="store_true", help="keep the frames an interrupted render completed")
    rd.add_argument("--random-cameras", type=int, default=0, metavar="N",
                    help="training set: N folders cam_NN, each with its own random camera (instead of --sensor)")
    rd.add_argument("--near-sensors", action="store_true",
                    help="with --random-cameras: odd cam_NN drawn near rc_visard / ZED, even ones broad")
    rd.set_defaults(func=cmd_render)

    tr = sub.add_parser("train", help="train a preset (DDP under torchrun)")
    tr.add_argument("--out", required=True)
    tr.add_argument("--data", help="STIOS-layout training set; omit to render on the fly")
    tr.add_argument("--preset", default="lite")
    tr.add_argument("--input-size", type=size_arg, metavar="HxW",
                    help="train at this network input (default the preset's); the weights then run at it")
    tr.add_argument("--steps", type=int, default=10000)
    tr.add_argument("--batch-size", type=int, default=8)
    tr.add_argument("--lr", type=float, default=3e-4)
    tr.add_argument("--disp-weight", type=float, help="weight of the disparity Huber loss (recipe: 0.1 lite, 1 paper)")
    tr.add_argument("--workers", type=int, default=1)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--val-data")
    tr.add_argument("--val-every", type=int, default=1000)
    tr.add_argument("--save-every", type=int, default=200, help="checkpoint every N steps")
    tr.add_argument("--save-minutes", type=float, default=15.0, help="... and at least every M minutes")
    tr.add_argument("--init", help="a checkpoint to fine-tune, 'imagenet' or 'none' (recipe: imagenet for lite)")
    tr.add_argument("--freeze", help="comma-separated modules kept fixed ('' for none; recipe: layer1,layer2 for lite)")
    tr.add_argument("--freeze-bn", help="comma-separated modules whose BatchNorm statistics stay fixed while "
                    "their weights train (e.g. layer1,layer2 after --freeze '')")
    tr.add_argument("--backbone-lr-scale", type=float, help="lr multiplier of layer1-4 (recipe: 0.3 for lite)")
    tr.add_argument("--object-disp-weight", type=float, metavar="W",
                    help="weight of object pixels in the disparity loss, background 1 (recipe: 4 lite, 1 paper)")
    tr.add_argument("--ema", type=float, metavar="DECAY",
                    help="moving average of the weights that validation scores and export ships (0: none; recipe: 0.999 lite)")
    tr.add_argument("--device", default="cpu")
    tr.add_argument("--threads", type=int, default=0)
    tr.set_defaults(func=cmd_train)

    pl = sub.add_parser("plot-log", help="plot a training log (CSV) to a PNG")
    pl.add_argument("csv")
    pl.add_argument("png")
    pl.add_argument("--title", default="")
    pl.set_defaults(func=cmd_plot_log)

    ex = sub.add_parser("export-weights", help="strip a training checkpoint to shippable weights")
    ex.add_argument("checkpoint")
    ex.add_argument("out")
    ex.add_argument("--raw", action="store_true", help="the last step's weights, not the run's moving average")
    ex.add_argument("--mask-layer", type=int, metavar="K",
                    help="store K as the decoder layer predictors read masks from (benchmarks/tune.py layer)")
    ex.add_argument("--extra-sizes", type=sizes_arg, metavar="HxW,...",
                    help="store the network inputs predictors average into their masks besides the main one "
                         "('none' to clear)")
    ex.add_argument("--mask-ensemble", action=argparse.BooleanOptionalAction, default=None,
                    help="store whether predictors read the matched mean of every decoder layer's masks, "
                         "matched to the mask layer (instr/read/layer_ensemble.py; benchmarks/tune.py layer)")
    ex.add_argument("--mirror", action=argparse.BooleanOptionalAction, default=None,
                    help="store whether predictors also read the mirrored pair into their masks (instr/read/mirror.py)")
    ex.add_argument("--refine", action=argparse.BooleanOptionalAction, default=None,
                    help="store whether predictors refine the disparity photometrically, with the default settings "
                         "(instr/read/photometric.py; benchmarks/tune.py refine)")
    ex.set_defaults(func=cmd_export)

    rf = sub.add_parser("train-refiner", help="train the mask refiner on rendered training-split frames and "
                        "write the weights with it")
    rf.add_argument("--data", required=True, help="comma-separated STIOS-layout training-split roots (never validation)")
    rf.add_argument("--weights", default="lite", help="our checkpoint whose reads it learns to refine")
    rf.add_argument("--out", required=True, help="where the weights with the refiner go")
    rf.add_argument("--steps", type=int, default=16000)
    rf.add_argument("--seed", type=int, default=0)
    rf.add_argument("--cache", help="folder for the predictor's reads of each root (reused when present) and the "
                    "run's resumable state (refiner_run.pt, written every 10 minutes)")
    rf.add_argument("--score", help="comma-separated training-split roots to score it on, beside the unrefined read")
    rf.add_argument("--log", help="append the training loss to this CSV (instr plot-log's columns)")
    rf.set_defaults(func=cmd_train_refiner)

    ev = sub.add_parser("eval", help="STIOS protocol on a STIOS-layout folder")
    ev.add_argument("--data", required=True)
    ev.add_argument("--sensor", required=True)
    ev.add_argument("--weights", default="lite")
    ev.add_argument("--json")
    ev.add_argument("--limit", type=int)
    ev.add_argument("--no-sgbm", action="store_true")
    ev.add_argument("--no-baseline", action="store_true", help="skip the classical baseline (SGBM + table plane)")
    ev.add_argument("--no-snap", action="store_true", help="masks as the network gives them, not snapped to image edges")
    ev.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "auto"])
    ev.add_argument("--input-size", type=size_arg, metavar="HxW", help=INPUT_SIZE_HELP)
    ev.add_argument("--extra-sizes", type=sizes_arg, metavar="HxW,...", help=EXTRA_SIZES_HELP)
    ev.add_argument("--mirror", action=argparse.BooleanOptionalAction, default=None, help=MIRROR_HELP)
    ev.add_argument("--refine", action=argparse.BooleanOptionalAction, default=None, help=REFINE_HELP)
    ev.add_argument("--refine-masks", action=argparse.BooleanOptionalAction, default=None, help=REFINE_MASKS_HELP)
    ev.add_argument("--layer", type=parse_layer, help=LAYER_HELP)
    ev.add_argument("--rerun", metavar="FILE.rrd")
    ev.set_defaults(func=cmd_eval)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except USER_ERRORS as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"instr: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
