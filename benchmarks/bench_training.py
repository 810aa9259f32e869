"""Training throughput on this machine: pairs/s for thread/worker splits, data sources and sizes.

    python benchmarks/bench_training.py [--steps 8] [--data ~/.cache/instr/tune]

Each row trains the lite preset as `instr train` does (its recipe: layer1/layer2 frozen, batch 8,
all decoder layers supervised, loss at stride 4) for a few steps after two warm-up steps and
reports the median pairs/s. Rows: model threads x rendering workers, frames rendered on the fly
against pre-rendered frames read from disk (STIOS layout, resized and augmented per sample), and
the network input size of a resolution schedule. Stop any training run first (kill -STOP) or the
rows measure the contention.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import sys
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from instr.model.presets import build_model, get_config  # noqa: E402
from instr.train.criterion import SetCriterion  # noqa: E402
from instr.train.data import RenderedStream, StiosTrainSet  # noqa: E402
from instr.train.loop import RECIPES, TrainOptions, make_optimizer, set_train_mode  # noqa: E402


def pairs_per_s(size: tuple[int, int], threads: int, workers: int, data: Path | None, steps: int,
                batch: int = 8) -> float:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    cfg = {**get_config("lite"), "input_size": list(size)}
    model = build_model(cfg)
    recipe = RECIPES["lite"]
    opts = TrainOptions(out=Path("."), freeze=recipe["freeze"], backbone_lr_scale=recipe["backbone_lr_scale"])
    optim = make_optimizer(model, opts)
    criterion = SetCriterion(disp_weight=recipe["disp_weight"])
    ds = StiosTrainSet(data, size, augment=True) if data else RenderedStream(size, seed=5)
    loader = DataLoader(ds, batch, num_workers=workers, shuffle=data is not None, drop_last=True,
                        persistent_workers=workers > 0)
    set_train_mode(model, opts.freeze)
    times, it = [], itertools.cycle(loader) if data else iter(loader)
    for k in range(steps + 2):
        t0 = time.perf_counter()
        b = next(it)
        res = model(b["left"], b["right"], decode="all", ratio=b["ratio"], full_res=False)
        terms = criterion(res.logits, b["segmap"], res.disparity, b["disparity"], res.disparity_estimates)
        optim.zero_grad(set_to_none=True)
        terms.total.backward()
        optim.step()
        if k >= 2:
            times.append(time.perf_counter() - t0)
    return batch / statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--data", default=str(Path.home() / ".cache/instr/tune"),
                    help="pre-rendered training-split frames (instr render --split train)")
    args = ap.parse_args()
    data = Path(args.data) if Path(args.data).is_dir() else None
    rows = [  # (size, threads, workers, source)
        ((192, 256), 2, 0, "rendered"), ((192, 256), 1, 1, "rendered"), ((192, 256), 2, 1, "rendered"),
        ((192, 256), 2, 0, "disk"), ((192, 256), 2, 1, "disk"), ((288, 384), 1, 1, "rendered"),
        ((288, 384), 2, 1, "disk"),
    ]
    print(f"{'input':>9}{'threads':>9}{'workers':>9}{'data':>10}{'pairs/s':>9}")
    for size, threads, workers, source in rows:
        if source == "disk" and data is None:
            continue
        rate = pairs_per_s(size, threads, workers, data if source == "disk" else None, args.steps)
        print(f"{size[1]}x{size[0]:>4}{threads:>9}{workers:>9}{source:>10}{rate:>9.2f}", flush=True)


if __name__ == "__main__":
    main()
