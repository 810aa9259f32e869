"""`instr` command line: predict, render, train, eval. Bad input: one line on stderr, exit code 2."""

from __future__ import annotations

import argparse
import sys

from instr import commands
from instr.camera import CameraError
from instr.checkpoint import CheckpointError
from instr.image_io import ImageError
from instr.stios import StiosError
from instr.synth.splits import SPLITS

USER_ERRORS = (ImageError, CameraError, CheckpointError, StiosError, FileNotFoundError, IsADirectoryError,
               NotADirectoryError, PermissionError, ValueError)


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


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default in its help, unless it has none (None, False) or the help names it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "default" in text:
            return text
        return super()._get_help_string(action)


def positive_int(text: str) -> int:
    """An integer >= 1 (argparse names the flag in its error)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def count_arg(text: str) -> int:
    """An integer >= 0."""
    value = int(text) if text.lstrip("-").isdigit() else None
    if value is None or value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be above 0, got {value}")
    return value


WEIGHTS_HELP = "the shipped weights by name (lite) or a weights file (ours or the released .pth)"
PRECISION_HELP = "fp32, or bf16 where the CPU has bf16 hardware (auto picks it when fast); bf16 falls back to fp32"


def read_options(sub: argparse.ArgumentParser) -> None:
    """The options that change the read (instr/read/settings.py), for predict and eval."""
    sub.add_argument("--input-size", type=size_arg, metavar="HxW", help=INPUT_SIZE_HELP)
    sub.add_argument("--extra-sizes", type=sizes_arg, metavar="HxW,...", help=EXTRA_SIZES_HELP)
    sub.add_argument("--mirror", action=argparse.BooleanOptionalAction, default=None, help=MIRROR_HELP)
    sub.add_argument("--refine", action=argparse.BooleanOptionalAction, default=None, help=REFINE_HELP)
    sub.add_argument("--refine-masks", action=argparse.BooleanOptionalAction, default=None, help=REFINE_MASKS_HELP)
    sub.add_argument("--layer", type=parse_layer, help=LAYER_HELP)


def build_parser() -> argparse.ArgumentParser:
    from instr.model.presets import PRESETS

    p = argparse.ArgumentParser(prog="instr", description="INSTR: unknown object segmentation from stereo images",
                                epilog="The browser app is its own command: instr-app (--help for its options; "
                                       "--annotate ROOT opens the annotator).", formatter_class=HelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, text: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=text, description=text, formatter_class=HelpFormatter)

    pr = command("predict", "segment one stereo pair")
    pr.add_argument("left", help="the rectified left image (PNG, JPEG, ...)")
    pr.add_argument("right", help="the rectified right image, the same size")
    pr.add_argument("--camera", help="rc_visard, zed, train or a camera.yaml (default: rc_visard, scaled to the image)")
    pr.add_argument("--weights", default="lite", help=WEIGHTS_HELP)
    pr.add_argument("--out", default="out", help="folder for the output files")
    pr.add_argument("--name", help="what the output files are named after (default: the left image's name, with "
                    "its sensor and surface folders in a STIOS layout)")
    pr.add_argument("--score-threshold", type=float, default=0.5, help="instances scoring below it are dropped")
    pr.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "auto"], help=PRECISION_HELP)
    read_options(pr)
    pr.add_argument("--max-disagreement", type=positive_float, metavar="PX",
                    help="leave out of the point cloud the pixels whose main and mirrored passes' disparities "
                         "disagree by more than PX, and those only the left view sees (needs the mirrored pass)")
    pr.add_argument("--rerun", metavar="FILE.rrd", help="also log the prediction to a rerun recording")
    pr.set_defaults(func=commands.cmd_predict)

    rd = command("render", "render synthetic table-top stereo scenes in the STIOS layout")
    rd.add_argument("--out", required=True, help="the STIOS-layout root to write")
    rd.add_argument("--sensor", default="rc_visard", help="rc_visard, zed or a camera.yaml")
    rd.add_argument("--surfaces", type=positive_int, default=2, help="surface folders per sensor")
    rd.add_argument("--frames-per-surface", type=positive_int, default=12, help="stereo pairs per surface")
    rd.add_argument("--seed", type=int, default=0, help="the scenes' seed (the same seed renders the same frames)")
    rd.add_argument("--width", type=positive_int, default=640, help="image width in pixels")
    rd.add_argument("--height", type=positive_int, default=480, help="image height in pixels")
    rd.add_argument("--split", default="train", choices=SPLITS,
                    help="val draws held-out families; domain2 is the second held-out domain; train2 is "
                    "train with more shape and texture variety; train3 is train2 under domain2's scene "
                    "conditions half the time (docs/data.md)")
    rd.add_argument("--workers", type=positive_int, default=2, help="rendering processes")
    rd.add_argument("--resume", action="store_true", help="keep the frames an interrupted render completed")
    rd.add_argument("--random-cameras", type=count_arg, default=0, metavar="N",
                    help="training set: N folders cam_NN, each with its own random camera (instead of --sensor)")
    rd.add_argument("--near-sensors", action="store_true",
                    help="with --random-cameras: odd cam_NN drawn near rc_visard / ZED, even ones broad")
    rd.set_defaults(func=commands.cmd_render)

    tr = command("train", "train a preset (DDP under torchrun); Ctrl-C or SIGTERM checkpoints and stops")
    tr.add_argument("--out", required=True, help="the run folder: last.pt (resumed from when present) and log.csv")
    tr.add_argument("--data", help="STIOS-layout training set (default: render frames on the fly)")
    tr.add_argument("--preset", default="lite", choices=sorted(PRESETS), help="the network to train")
    tr.add_argument("--input-size", type=size_arg, metavar="HxW",
                    help="train at this network input (default: the preset's); the weights then run at it")
    tr.add_argument("--steps", type=positive_int, default=10000, help="optimizer steps in all (a resumed run goes on to it)")
    tr.add_argument("--batch-size", type=positive_int, default=8, help="stereo pairs per step (per process)")
    tr.add_argument("--lr", type=positive_float, default=3e-4, help="peak learning rate (the log's lr column)")
    tr.add_argument("--warmup", type=count_arg, metavar="STEPS",
                    help="linear warm-up steps (default: a tenth of --steps, at most 200)")
    tr.add_argument("--disp-weight", type=float, help="weight of the disparity Huber loss (default: the recipe's, "
                    "0.1 lite, 1 paper)")
    tr.add_argument("--workers", type=count_arg, default=1, help="data-loader processes (0: load in this one)")
    tr.add_argument("--seed", type=int, default=0, help="seed of the data order, augmentation and initialisation")
    tr.add_argument("--val-data", help="a STIOS-layout folder scored every --val-every steps (not trained on)")
    tr.add_argument("--val-every", type=positive_int, default=1000, help="validation interval in steps")
    tr.add_argument("--save-every", type=positive_int, default=200, help="checkpoint every N steps")
    tr.add_argument("--save-minutes", type=positive_float, default=15.0, help="... and at least every M minutes")
    tr.add_argument("--init", help="weights to start from: lite (shipped), a weights file, 'imagenet' or 'none' "
                    "(default: the recipe's, imagenet for lite); the run keeps their read and mask refiner")
    tr.add_argument("--freeze", help="comma-separated modules kept fixed ('' for none; default: the recipe's, "
                    "layer1,layer2 for lite)")
    tr.add_argument("--freeze-bn", help="comma-separated modules whose BatchNorm statistics stay fixed while "
                    "their weights train (e.g. layer1,layer2 after --freeze '')")
    tr.add_argument("--backbone-lr-scale", type=positive_float, help="lr multiplier of layer1-4 (default: the "
                    "recipe's, 0.3 for lite; the log's lr_backbone column)")
    tr.add_argument("--object-disp-weight", type=float, metavar="W",
                    help="weight of object pixels in the disparity loss, background 1 (default: the recipe's, "
                         "4 lite, 1 paper)")
    tr.add_argument("--ema", type=float, metavar="DECAY",
                    help="moving average of the weights that validation scores and export ships (0: none; "
                         "default: the recipe's, 0.999 lite)")
    tr.add_argument("--device", default="cpu", help="cpu, or cuda where there is a GPU")
    tr.add_argument("--threads", type=count_arg, default=0, help="torch intra-op threads (0: torch's default)")
    tr.set_defaults(func=commands.cmd_train)

    ft = command("finetune", "fine-tune weights on your labelled frames (gt/NN.png, as the annotator writes "
                 "them), with rendered frames replayed so the rest is not forgotten; Ctrl-C checkpoints, the "
                 "same command resumes")
    ft.add_argument("--data", required=True, help="a STIOS-layout root: every frame with a gt PNG is trained on")
    ft.add_argument("--out", required=True, help="the weights file to write (its run folder: OUT's name + .run)")
    ft.add_argument("--weights", default="lite", help="the weights to start from: " + WEIGHTS_HELP)
    ft.add_argument("--minutes", type=positive_float, default=15.0, help="the time budget; the run stops at it")
    ft.add_argument("--run", help="the run folder (default: beside --out, OUT's name + .run)")
    ft.add_argument("--seed", type=int, default=0, help="seed of the sample order, augmentation and replay")
    ft.add_argument("--threads", type=count_arg, default=0, help="torch intra-op threads (0: torch's default)")
    ft.add_argument("--workers", type=count_arg, default=1, help="data-loader processes (0: load in this one)")
    ft.set_defaults(func=commands.cmd_finetune)

    pl = command("plot-log", "plot a training log (CSV) to a PNG")
    pl.add_argument("csv", help="a run's log.csv")
    pl.add_argument("png", help="the PNG to write")
    pl.add_argument("--title", default="", help="the figure's title")
    pl.set_defaults(func=commands.cmd_plot_log)

    ex = command("export-weights", "strip a training checkpoint to shippable weights, with its read")
    ex.add_argument("checkpoint", help="a run's last.pt (or exported weights, written again with the read asked for)")
    ex.add_argument("out", help="the weights file to write")
    ex.add_argument("--raw", action="store_true", help="the last step's weights, not the run's moving average")
    ex.add_argument("--plain-read", action="store_true",
                    help="store no read and no mask refiner: one input, the last layer, nothing refined (the "
                         "published read); the flags below still apply")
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
    ex.add_argument("--refine-masks", action=argparse.BooleanOptionalAction, default=None,
                    help="keep (default) or drop the mask refiner the checkpoint carries")
    ex.set_defaults(func=commands.cmd_export)

    rf = command("train-refiner", "train the mask refiner on rendered training-split frames and write the "
                 "weights with it")
    rf.add_argument("--data", required=True, help="comma-separated STIOS-layout training-split roots (never validation)")
    rf.add_argument("--weights", default="lite", help="our checkpoint whose reads it learns to refine")
    rf.add_argument("--out", required=True, help="where the weights with the refiner go")
    rf.add_argument("--steps", type=positive_int, default=16000, help="optimizer steps")
    rf.add_argument("--seed", type=int, default=0, help="seed of the crops' order and the initialisation")
    rf.add_argument("--cache", help="folder for the predictor's reads of each root (reused when present) and the "
                    "run's resumable state (refiner_run.pt, written every 10 minutes)")
    rf.add_argument("--score", help="comma-separated training-split roots to score it on, beside the unrefined read")
    rf.add_argument("--log", help="append the training loss to this CSV (instr plot-log's columns)")
    rf.set_defaults(func=commands.cmd_train_refiner)

    ev = command("eval", "STIOS protocol on a STIOS-layout folder, beside the classical baseline and SGBM")
    ev.add_argument("--data", required=True, help="a STIOS-layout root with gt (and depth for the disparity figures)")
    ev.add_argument("--sensor", required=True, help="the sensor folder under --data to score")
    ev.add_argument("--weights", default="lite", help=WEIGHTS_HELP)
    ev.add_argument("--json", help="also write every figure, per frame too, to this JSON file")
    ev.add_argument("--limit", type=positive_int, help="score only the first N labelled frames")
    ev.add_argument("--no-sgbm", action="store_true", help="leave OpenCV SGBM's disparity out")
    ev.add_argument("--no-baseline", action="store_true", help="skip the classical baseline (SGBM + table plane)")
    ev.add_argument("--no-snap", action="store_true", help="masks as the network gives them, not snapped to image edges")
    ev.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "auto"], help=PRECISION_HELP)
    read_options(ev)
    ev.add_argument("--rerun", metavar="FILE.rrd", help="also log the figures to a rerun recording")
    ev.set_defaults(func=commands.cmd_eval)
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
