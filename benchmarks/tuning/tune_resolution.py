"""Choose the network input size a lite model runs at, on rendered TRAINING-split frames.

    instr render --out ~/.cache/instr/tune --sensor rc_visard --surfaces 2 --frames-per-surface 12 \\
        --seed 77 --split train
    python benchmarks/tune.py resolution ~/.cache/instr/tune [--sensor rc_visard] [--weights lite] \\
        [--sizes 192x256 240x320 288x384 336x448]

One `instr eval` (no classical baseline) per size on the same 480x640 frames: mIoU / F1 (STIOS
protocol), boundary F (Xie et al.), false instances per frame, disparity EPE on object pixels, the
table plane's RMS and the mean set_stereo_pair latency. Never run it on validation or held-out
frames: the chosen size is the lite preset's ``infer_size`` (instr/model/presets.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from instr.eval.evaluate import evaluate  # noqa: E402
from instr.model.presets import parse_size  # noqa: E402
from instr.predictor import Predictor  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--sensor", default="rc_visard")
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--sizes", nargs="+", default=["192x256", "240x320", "288x384", "336x448"])
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"{'input':>9} {'mIoU':>6} {'F1':>6} {'bound F':>8} {'false/fr':>9} {'EPE px':>7} {'table mm':>9} {'ms':>5}")
    for text in args.sizes:
        predictor = Predictor.load(args.weights, input_size=parse_size(text), extra_sizes=[],
                                   mirror=False)  # that input alone
        res = evaluate(predictor, args.data, args.sensor, with_sgbm=False, progress=False, baseline=None)
        d = res["disparity"]
        print(f"{text:>9} {res['miou']:6.1f} {res['f1']:6.1f} {res['uois']['boundary_f']:8.1f} "
              f"{res['num_false']:9.2f} {d['instr_epe']:7.2f} {d['instr_table_rms_mm']:9.0f} "
              f"{res['latency_ms']:5.0f}", flush=True)


if __name__ == "__main__":
    main()
