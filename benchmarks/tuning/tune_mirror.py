"""Choose whether a lite model also reads the mirrored pair (instr/read/mirror.py), on rendered
TRAINING-split frames.

    python benchmarks/tune.py mirror ~/.cache/instr/tune [~/.cache/instr/tune2 ...] [--weights lite]
        [--threads 2]

For each sensor, over every root's frames of it: the weights' default read without and with the
mirrored pass (the same main and extra input sizes), one ``instr eval`` each without the classical
baseline: mIoU / F1 (STIOS protocol), boundary F (Xie et al.), instances that are not an object per
frame, object EPE, the table plane's RMS and the mean set_stereo_pair latency, frame means. Never
run it on validation or held-out frames: the choice is stored with ``instr export-weights CKPT OUT
--mirror``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from instr.eval.evaluate import evaluate  # noqa: E402
from instr.model.presets import format_sizes  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402

COLUMNS = [("mIoU", "iou", 100), ("F1", "f1", 100), ("bound F", "boundary_f", 100), ("false/fr", "num_false", 1),
           ("EPE px", "disp_epe", 1), ("table mm", "table_rms_m", 1000), ("ms", "latency_ms", 1)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+", type=Path)
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    predictors = {mirror: Predictor.load(args.weights, mirror=mirror) for mirror in (False, True)}
    sizes = format_sizes((predictors[True].input_size, *predictors[True].extra_sizes))
    sensors = sorted({s for root in args.roots for s in StiosDataset(root).sensors()})
    print(f"{'sensor':>10} {'read':>36} " + " ".join(f"{name:>8}" for name, _, _ in COLUMNS))
    for sensor in sensors:
        for mirror, predictor in predictors.items():
            rows = [r for root in args.roots if sensor in StiosDataset(root).sensors()
                    for r in evaluate(predictor, root, sensor, with_sgbm=False, progress=False,
                                      baseline=None)["per_frame"]]
            cells = [np.nanmean([r[key] for r in rows]) * scale for _, key, scale in COLUMNS]
            read = sizes + ("+mirrored" if mirror else "")
            print(f"{sensor:>10} {read:>36} " + " ".join(f"{c:8.2f}" for c in cells) + f"  ({len(rows)} frames)",
                  flush=True)


if __name__ == "__main__":
    main()
