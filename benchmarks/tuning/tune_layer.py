"""Choose the decoder layer (or the layer ensemble) whose masks a predictor reads, on rendered
TRAINING-split frames.

    python benchmarks/tune.py layer ~/.cache/instr/tune [~/.cache/instr/tune2 ...] [--weights lite]
        [--threads 2]

Every decoder layer predicts the full set of masks (each is trained with its own Hungarian matching),
so any of them can be read. For each layer, on every sensor folder of every root: the published
protocol's mIoU / F1, UOIS boundary F of the exclusive instances, and instances that are not an object
(``metrics.false_instances``), frame means. The recommendation printed last is the last layer (the
published choice) unless another beats it by at least ``--margin`` mIoU on every sensor without more
non-object instances on any; of those, the best mean mIoU. The margin is there because these frames
are the training distribution: on the phase-4 weights layer 0 was 4 mIoU better on ZED here and 1.9
worse on ZED validation. The candidates include "mean": the matched mean of every layer's masks,
matched to the last layer (``instr/read/layer_ensemble.py``). Store the choice with ``instr export-weights
CKPT OUT --mask-layer K`` or ``--mask-ensemble``. Never run on validation or held-out frames.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from instr.eval.metrics import false_instances, stios_scores, xie_scores  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.read.layer_ensemble import ENSEMBLE  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402


def layer_scores(predictor: Predictor, roots: list[Path]) -> dict[tuple[str, int | str], np.ndarray]:
    """(sensor, layer or ENSEMBLE) -> (frames, 4) rows of mIoU, F1, boundary F (fractions) and
    non-object instances."""
    rows: dict[tuple[str, int | str], list[tuple[float, float, float, int]]] = {}
    for root in roots:
        for sensor in StiosDataset(root).sensors():
            ds = StiosDataset(root, sensor)
            for ref in (f for f in ds.frames if f.gt is not None):
                fr = ds.load(ref)
                predictor.set_stereo_pair(fr.left, fr.right, fr.camera, decode="all")
                for layer in [*range(predictor.num_layers), ENSEMBLE]:
                    s = stios_scores((predictor.probabilities(layer) >= 0.5).numpy(), fr.gt)
                    inst = predictor.instances(0.5, layer=layer).instances
                    rows.setdefault((sensor, layer), []).append(
                        (s["iou"], s["f1"], xie_scores(inst, fr.gt)["boundary_f"], false_instances(inst, fr.gt)))
    return {k: np.array(v, dtype=np.float64) for k, v in rows.items()}


def recommend(scores: dict[tuple[str, int | str], np.ndarray], sensors: list[str], n_layers: int,
              margin: float) -> int | str:
    """The last layer, unless other layers or the ensemble gain ``margin`` (fraction) mIoU on every
    sensor with no more non-object instances on any: then the best of those by mean mIoU."""
    last = n_layers - 1

    def m(s: str, k: int | str, col: int) -> float:
        return float(scores[(s, k)][:, col].mean())

    candidates = [*range(last), *([ENSEMBLE] if (sensors[0], ENSEMBLE) in scores else [])]
    better = [k for k in candidates if all(m(s, k, 0) >= m(s, last, 0) + margin and m(s, k, 3) <= m(s, last, 3)
                                           for s in sensors)]
    return max(better, key=lambda k: np.mean([m(s, k, 0) for s in sensors])) if better else last


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+", type=Path, help="rendered TRAINING-split frames (never validation)")
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--margin", type=float, default=1.0, help="mIoU points a layer must gain on every sensor")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    # the ensemble is matched to the last layer; one network input (the layers are what is compared)
    predictor = Predictor.load(args.weights, layer=-1, extra_sizes=[], mirror=False)
    stored = predictor.config.get("mask_layer", "last") if not predictor.config.get("mask_ensemble") else "mean"
    scores = layer_scores(predictor, args.roots)
    sensors = sorted({s for s, _ in scores})
    print(f"weights {args.weights}, stored mask layer {stored}; frames per sensor: "
          + ", ".join(f"{s} {len(scores[(s, 0)])}" for s in sensors))
    print("| layer | " + " | ".join(f"{s} mIoU / F1 / boundary F / false" for s in sensors) + " | mean mIoU |")
    print("|---|" + "---|" * (len(sensors) + 1))
    means = []
    for layer in [*range(predictor.num_layers), ENSEMBLE]:
        cells = []
        for s in sensors:
            m = scores[(s, layer)].mean(0)
            cells.append(f"{100 * m[0]:.1f} / {100 * m[1]:.1f} / {100 * m[2]:.1f} / {m[3]:.2f}")
        means.append(float(np.mean([scores[(s, layer)][:, 0].mean() for s in sensors])))
        print(f"| {'mean' if layer == ENSEMBLE else layer} | " + " | ".join(cells) + f" | {100 * means[-1]:.1f} |")
    choice = recommend(scores, sensors, predictor.num_layers, args.margin / 100)
    print("recommended: " + ("--mask-ensemble (the matched mean of all layers)" if choice == ENSEMBLE
                             else f"mask layer {choice}"))


if __name__ == "__main__":
    main()
