"""What each `instr` command does (``instr/cli.py`` parses the command line and reports errors)."""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
from pathlib import Path

from instr.camera import CAMERA_PRESETS, Camera
from instr.image_io import ImageError


def camera_arg(value: str | None, width: int, height: int, flag: str = "--camera") -> Camera:
    """A preset name or a camera YAML path, scaled to the image size; ValueError naming the flag and
    the presets for anything else."""
    if value is None:
        return Camera.preset("rc_visard", width, height)
    if value in CAMERA_PRESETS:
        return Camera.preset(value, width, height)
    if not Path(value).is_file():
        raise ValueError(f"{flag} {value!r}: not a camera preset ({', '.join(CAMERA_PRESETS)}) and no such camera file")
    return Camera.from_yaml(value).scaled(width, height)


def output_name(left: str, name: str | None, out: Path) -> str:
    """What predict names its files after: ``name``, else the left image's name, with its sensor and
    surface folders in a STIOS layout (``zed_surface_00_01``), and with its folder's name when files
    of that name in ``out`` came from another image: same-named frames never overwrite each other."""
    if name:
        return name
    path = Path(left)
    stem = path.stem
    if path.parent.name == "left_rgb" and len(path.parents) >= 3:
        stem = f"{path.parent.parent.parent.name}_{path.parent.parent.name}_{stem}"
    from instr.export import written_from

    earlier = written_from(out, stem)
    if earlier is not None and earlier != str(path.resolve()):
        stem = f"{path.resolve().parent.name}_{stem}"
    return stem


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
    files = write_prediction(out, output_name(args.left, args.name, out), pred, points, colors,
                             predictor.disparity_disagreement(),
                             predictor.network_disparity() if predictor.refine is not None else None,
                             source=str(Path(args.left).resolve()))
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
    camera = camera_arg(args.sensor, args.width, args.height, "--sensor")
    sensor = args.sensor if args.sensor in CAMERA_PRESETS else Path(args.sensor).stem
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
    from instr.train.loop import RECIPES, TrainingInterrupted, TrainOptions, train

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
                        device=args.device, threads=args.threads, warmup=args.warmup)
    try:
        path = train(opts)
    except TrainingInterrupted as stop:
        print(f"instr train: stopped by {stop}", file=sys.stderr, flush=True)
        return 128 + stop.signum  # 130 for SIGINT, 143 for SIGTERM, as a shell reports them
    print(f"checkpoint: {path}")
    return 0


def cmd_finetune(args: argparse.Namespace) -> int:
    from instr.train.finetune import finetune
    from instr.train.loop import TrainingInterrupted

    try:
        res = finetune(args.data, args.out, args.weights, args.minutes, args.run, args.seed, args.threads,
                       args.workers)
    except TrainingInterrupted as stop:
        print(f"instr finetune: stopped by {stop}", file=sys.stderr, flush=True)
        return 128 + stop.signum
    print(f"fine-tuned on {res.frames} labelled frames; wrote {res.weights} (run: {res.run_dir})")
    print(f"read: {res.read}")
    print(f"use it with --weights {res.weights} (instr predict, instr eval, instr-app)")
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
    """Strip a training checkpoint to weights + config (what assets/ ships): ``weights.export_weights``."""
    from instr.weights import export_weights

    changes = {"mask_layer": args.mask_layer, "mask_ensemble": args.mask_ensemble, "extra_sizes": args.extra_sizes,
               "mirror": args.mirror, "refine": args.refine}
    done = export_weights(args.checkpoint, args.out, raw=args.raw, plain_read=args.plain_read,
                          refine_masks=args.refine_masks, **changes)
    if not done["training"]:
        print(f"{args.checkpoint} holds weights already exported (no training state): written again with the "
              "read asked for", flush=True)
    print(f"wrote {args.out} ({done['steps']} steps{', EMA weights' if done['ema'] else ''}{done['phrase']})")
    print(f"read: {done['read'].describe()}")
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
