"""Where a preset's forward pass spends its time: wall time per module and the top operators.

    python benchmarks/profile_model.py [--preset paper] [--precision fp32|bf16] [--corr grid|shift] [--fuse]
                                       [--runs 3] [--threads 2]

Per-module figures come from forward pre/post hooks (synchronous on CPU; medians over the runs,
after one warm-up) on the model's top-level parts and the blocks of the deep levels; "post" is
what Predictor.predict adds on top of the forward (upsampling, instances). The operator table is
torch.profiler's self CPU time for one run. Paper weights: the parity weights when present, else
random (speed does not depend on the values).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_inference import make_predictor, scene  # noqa: E402

from instr.model.heads import FPNDecoder  # noqa: E402


def timed_modules(model: torch.nn.Module) -> list[tuple[str, torch.nn.Module]]:
    """Top-level parts, plus the blocks of the backbone levels and transformer layers."""
    out = []
    for name, mod in model.named_children():
        kids = list(mod.named_children())
        if name.startswith("layer") or name == "transformer":
            for k, sub in kids:
                if name == "transformer":
                    for kk, subsub in sub.named_children():
                        out.append((f"{name}.{k}.{kk}", subsub))
                else:
                    out.append((f"{name}.{k}", sub))
        out.append((name, mod))
    return out


def timed(fn, times: dict[str, list[float]], name: str):
    """fn, appending its wall time in ms to times[name] on each call."""
    def call(*args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        times[name].append((time.perf_counter() - t0) * 1000)
        return out
    return call


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--precision", default="fp32", choices=["fp32", "bf16"])
    ap.add_argument("--fuse", action="store_true", help="fold BatchNorm (the app's paper path; lite always folds)")
    ap.add_argument("--corr", default=None, help="correlation method override (grid, shift)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--ops", type=int, default=25, help="operator rows to print")
    ap.add_argument("--lite-weights", help="a checkpoint, or 'none' for the current lite preset with random weights "
                                           "(default: the shipped file)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = {"preset": args.preset, "mode": "predictor", "precision": args.precision}
    if args.corr:
        cfg["corr"] = args.corr
    if args.fuse:
        cfg["fuse"] = True
    pred = make_predictor(cfg, None, args.lite_weights, args.precision)
    left, right = scene()
    times: dict[str, list[float]] = defaultdict(list)
    starts: dict[str, float] = {}
    handles = []
    for name, mod in timed_modules(pred.model):
        handles.append(mod.register_forward_pre_hook(lambda m, a, n=name: starts.__setitem__(n, time.perf_counter())))
        handles.append(mod.register_forward_hook(
            lambda m, a, o, n=name: times[n].append((time.perf_counter() - starts[n]) * 1000)))
        if isinstance(mod, FPNDecoder):  # inference calls infer_attention, which hooks do not see
            mod.infer_attention = timed(mod.infer_attention, times, name)
    totals, posts = [], []
    for i in range(args.runs + 1):
        if i == 1:
            times.clear()
        t0 = time.perf_counter()
        pred.set_stereo_pair(left, right)
        t1 = time.perf_counter()
        pred.predict()
        t2 = time.perf_counter()
        if i:
            totals.append((t1 - t0) * 1000)
            posts.append((t2 - t1) * 1000)
    for h in handles:
        h.remove()
    total = statistics.median(totals)
    print(f"{args.preset} {args.precision} corr={pred.model.corr_layer1.method}, {args.threads} threads, "
          f"{args.runs} runs: set_stereo_pair {total:.0f} ms, predict {statistics.median(posts):.0f} ms (median)")
    print(f"{'module':<40}{'ms/call':>10}{'calls':>7}{'ms/pass':>10}{'% of pass':>11}")
    for name, ts in times.items():
        per_pass = sum(ts) / args.runs
        if per_pass < 0.005 * total:
            continue
        print(f"{name:<40}{statistics.median(ts):>10.1f}{len(ts) // args.runs:>7}{per_pass:>10.1f}"
              f"{100 * per_pass / total:>10.1f}%")
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        pred.set_stereo_pair(left, right)
        pred.predict()
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.ops))


if __name__ == "__main__":
    main()
