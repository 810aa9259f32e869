"""Fine-tuning on a user's own labelled scenes: what `instr finetune` and the annotator's "Fine-tune on
my labels" run.

Every frame under the root with a gt PNG (what the annotator writes) is a training sample; depth is
used where a frame has one, and the disparity loss leaves the others out. What keeps the shipped read
good: the lite recipe's frozen early levels and lower backbone rate, a low peak learning rate, the
moving average of the weights, augmentation, and rendered training frames replayed among the user's
(``REPLAY`` of the samples) so the model does not forget what it knew. The run checkpoints and
resumes like `instr train` (its folder, ``run_dir``), and ends in one weights file that reads like
the weights it started from: the same read settings and the same mask refiner.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2

from instr.image_io import ImageError
from instr.stios import StiosDataset, StiosError
from instr.train.loop import RECIPES, TrainOptions, train
from instr.weights import export_weights

REPLAY = 0.5  # share of rendered training frames among the samples
LR = 5e-5  # peak rate: a sixth of lite's last phase, the model is already good
EMA = 0.99  # a short run's moving average (lite's 0.999 would lag hundreds of steps behind)
BATCH = 4
MAX_STEPS = 100_000  # a cap only: a time budget ends the run


@dataclass
class FinetuneResult:
    weights: Path  # the written weights file
    run_dir: Path  # the resumable run (last.pt, log.csv)
    frames: int  # labelled frames trained on
    read: str  # the read the weights carry (``ReadSettings.describe``)


def labelled_frames(root: str | Path) -> int:
    """The number of labelled frames under ``root``, each checked once: ValueError (one line) for none,
    and for a gt PNG or view that cannot be read or whose size does not match its views."""
    ds = StiosDataset(root)
    refs = [f for f in ds.frames if f.gt is not None]
    if not refs:
        raise StiosError(f"no labelled frame under {root}: label frames with the annotator (gt/NN.png) first")
    for ref in refs:
        try:
            fr = ds.load(ref)
        except ImageError as exc:
            raise ImageError(f"{ref.key}: {str(exc).splitlines()[0]}") from None
        gh, gw = cv2.imread(str(ref.gt), cv2.IMREAD_UNCHANGED).shape[:2]  # as stored: load resizes it
        h, w = fr.left.shape[:2]
        if abs(gw / gh - w / h) > 0.01 * w / h:  # another resolution of the same view is fine (real STIOS)
            raise StiosError(f"{ref.key}: gt is {gw}x{gh} but the image is {w}x{h}")
    return len(refs)


def default_run_dir(out: str | Path) -> Path:
    """Where the run for ``out`` keeps its checkpoint and log: beside it, ``<out stem>.run``."""
    out = Path(out)
    return out.with_name(out.stem + ".run")


def finetune(data: str | Path, out: str | Path, weights: str | Path = "lite", minutes: float = 15.0,
             run_dir: str | Path | None = None, seed: int = 0, threads: int = 0, workers: int = 1,
             progress: bool = True, steps: int = MAX_STEPS) -> FinetuneResult:
    """Fine-tune ``weights`` on the labelled frames under ``data`` for ``minutes`` (resuming the run
    in ``run_dir`` when it has one) and write the result to ``out``. The run's network input is the
    start weights' own."""
    from instr.weights import load_model

    frames = labelled_frames(data)
    _, config, _ = load_model(weights)
    run = Path(run_dir) if run_dir else default_run_dir(out)
    recipe = RECIPES["lite"] if str(config.get("preset", "")).startswith("lite") else RECIPES["paper"]
    size = config.get("infer_size") or config["input_size"]
    opts = TrainOptions(out=run, data=Path(data), preset=config.get("preset", "lite"),
                        input_size=(int(size[0]), int(size[1])), steps=steps, batch_size=BATCH, lr=LR,
                        warmup=20, disp_weight=recipe["disp_weight"], workers=workers, seed=seed,
                        save_every=100, save_minutes=5.0, init=weights, freeze=recipe["freeze"],
                        backbone_lr_scale=recipe["backbone_lr_scale"], object_disp_weight=recipe["object_disp_weight"],
                        ema=EMA, threads=threads, progress=progress, replay=REPLAY, minutes=minutes)
    last = train(opts)
    done = export_weights(last, out)
    return FinetuneResult(Path(out), run, frames, done["read"].describe())
