"""Choose the instance filter (score threshold, minimum area) on rendered TRAINING-split frames.

    python benchmarks/tune.py instances ~/.cache/instr/tune [--sensor rc_visard] [--weights lite]

For each setting: predicted instances per frame against gt objects, instances that are not an
object (``metrics.false_instances``), UOIS overlap F and boundary F (Xie et al.). Never run on
validation or held-out frames: the chosen values are Predictor.predict's defaults.
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from tune_edges import tuning_arguments  # noqa: E402

from instr.eval.metrics import false_instances, xie_scores  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402


def main() -> None:
    ap = tuning_arguments(__doc__)
    ap.add_argument("--scores", default="0.5,0.6,0.7,0.8")
    ap.add_argument("--areas", default="0,0.0002,0.0005,0.001,0.003", help="minimum area as a fraction of the image")
    args = ap.parse_args()
    torch.set_num_threads(2)
    predictor = Predictor.load(args.weights)
    ds = StiosDataset(args.root, args.sensor)
    refs = [f for f in ds.frames if f.gt is not None]
    settings = list(itertools.product([float(s) for s in args.scores.split(",")],
                                      [float(a) for a in args.areas.split(",")]))
    rows: dict[tuple[float, float], list[dict]] = {s: [] for s in settings}
    for ref in refs:
        fr = ds.load(ref)
        predictor.set_stereo_pair(fr.left, fr.right, fr.camera)
        n_gt = len(np.unique(fr.gt[fr.gt > 0]))
        for score, area in settings:
            inst = predictor.instances(score, int(area * fr.gt.size)).instances
            x = xie_scores(inst, fr.gt)
            rows[(score, area)].append({"pred": int(inst.max()), "gt": n_gt, "false": false_instances(inst, fr.gt),
                                        "overlap_f": x["overlap_f"], "boundary_f": x["boundary_f"]})
    print(f"{len(refs)} frames of {args.root}/{args.sensor}, weights {args.weights}")
    print(f"{'score':>6}{'min area':>10}{'instances':>11}{'objects':>9}{'false/frame':>13}{'overlap F':>11}"
          f"{'boundary F':>12}")
    for (score, area), rs in rows.items():
        m = {k: float(np.mean([r[k] for r in rs])) for k in rs[0]}
        print(f"{score:>6.2f}{area:>10.4f}{m['pred']:>11.2f}{m['gt']:>9.2f}{m['false']:>13.2f}"
              f"{100 * m['overlap_f']:>11.1f}{100 * m['boundary_f']:>12.1f}")


if __name__ == "__main__":
    main()
