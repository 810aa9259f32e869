"""Side-by-side tables of `make eval` results (JSON written by `instr eval --json`), one row per tag.

    python benchmarks/compare_evals.py TAG [TAG ...] [--dir ~/.cache/instr/eval]

For each evaluated set and sensor (files TAG_<set>_<sensor>.json): mIoU / F1, the classical
baseline's mIoU / F1 from the same run, boundary F, the smallest per-surface margin over the
baseline, non-object instances per frame, disparity EPE on object pixels beside SGBM's, and the
table plane's RMS residual as measured and stated at 0.6 m (metrics.table_flatness). Markdown, so
rows can go into the model card as they are.

    python benchmarks/compare_evals.py SHIPPED [PREVIOUS] --detail

prints the model card's detailed tables instead: per set and sensor the shipped weights, the
previous ones and the classical baseline (precision / recall, instance counts, UOIS overlap and
boundary F), the per-surface margins over the baseline, and disparity beside SGBM.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

SETS = [("val", "rc_visard"), ("val", "zed"), ("domain2", "rc_visard"), ("domain2", "zed"),
        ("demo", "rc_visard"), ("demo", "zed")]


def _results(tags: list[str], folder: Path, split: str, sensor: str) -> list[tuple[str, dict]]:
    return [(tag, json.loads(p.read_text())) for tag in tags if (p := folder / f"{tag}_{split}_{sensor}.json").exists()]


def _f(v: float | None, nd: int = 1) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def row(tag: str, res: dict) -> str:
    """One markdown table row for one tag's result on one set and sensor."""
    base = res.get("baseline", {})
    margins = [s["miou"] - base["per_surface"][k]["miou"] for k, s in res["per_surface"].items()
               if k in base.get("per_surface", {})]
    d = res.get("disparity", {})
    size = "x".join(str(v) for v in res.get("input_size", [])) or "?"
    return (f"| {tag} | {size} | {_f(res['miou'])} / {_f(res['f1'])} | {_f(base.get('miou'))} / {_f(base.get('f1'))} "
            f"| {_f(res['uois']['boundary_f'])} | {_f(min(margins) if margins else None)} "
            f"| {_f(res.get('num_false'), 2)} | {_f(d.get('instr_epe'), 2)} / {_f(d.get('sgbm_epe'), 2)} "
            f"| {_f(d.get('instr_table_rms_mm'), 0)} / {_f(d.get('sgbm_table_rms_mm'), 0)} "
            f"| {_f(d.get('instr_table_rms_06_mm'), 1)} / {_f(d.get('sgbm_table_rms_06_mm'), 1)} |")


def detail(tags: list[str], folder: Path) -> None:
    """The model card's tables for ``tags[0]`` (shipped) beside ``tags[1:]`` and the baseline."""
    names = ["**INSTR lite**"] + [f"previous ({t})" for t in tags[1:]]
    print("| set | sensor | method | mIoU | F1 | precision / recall | instances (gt) | not an object / frame "
          "| UOIS overlap F | boundary F |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    margins = []
    for split, sensor in SETS:
        found = _results(tags, folder, split, sensor)
        if not found:
            continue
        label = split.replace("domain2", "domain 2")
        for name, (_, res) in zip(names, found):
            u = res["uois"]
            print(f"| {label} | {sensor} | {name} | {_f(res['miou'])} | {_f(res['f1'])} | {_f(res['precision'])} / "
                  f"{_f(res['recall'])} | {_f(res['num_pred'])} ({_f(res['num_gt'])}) | {_f(res['num_false'], 2)} "
                  f"| {_f(u['overlap_f'])} | {_f(u['boundary_f'])} |")
        b = found[0][1]["baseline"]
        print(f"| {label} | {sensor} | classical baseline | {_f(b['miou'])} | {_f(b['f1'])} | {_f(b['precision'])} / "
              f"{_f(b['recall'])} | {_f(b['num_pred'])} ({_f(found[0][1]['num_gt'])}) | | {_f(b['uois']['overlap_f'])} "
              f"| {_f(b['uois']['boundary_f'])} |")
        surf = found[0][1]["per_surface"]
        margins.append(f"{label} {sensor} " + ", ".join(
            f"{_f(v['miou'])} / {_f(b['per_surface'][k]['miou'])} ({v['miou'] - b['per_surface'][k]['miou']:+.1f})"
            for k, v in surf.items() if k in b["per_surface"]))
    print("\nPer surface (INSTR / baseline mIoU, margin): " + "; ".join(margins) + ".\n")
    print("| set | sensor | " + " | ".join(f"{t} EPE / >3 px" for t in tags) + " | where the views agree (coverage) "
          "| OpenCV SGBM (coverage) | table RMS " + " / ".join(tags) + " / SGBM mm | at 0.6 m, mm | table depth m |")
    print("|---|---|" + "---|" * (len(tags) + 5))
    for split, sensor in SETS:
        found = _results(tags, folder, split, sensor)
        if not found:
            continue
        ds = [r["disparity"] for _, r in found]
        d0 = ds[0]
        print(f"| {split.replace('domain2', 'domain 2')} | {sensor} | "
              + " | ".join(f"{_f(d['instr_epe'], 2)} / {_f(d['instr_bad3'], 0)}%" for d in ds)
              + f" | {_f(d0.get('instr_agree_epe'), 2)} / {_f(d0.get('instr_agree_bad3'), 0)}% "
              f"({_f(d0.get('instr_agree_coverage'), 0)}%)"
              + f" | {_f(d0['sgbm_epe'], 2)} / {_f(d0['sgbm_bad3'], 0)}% ({_f(d0['sgbm_coverage'], 0)}%) | "
              + " / ".join(_f(d["instr_table_rms_mm"], 0) for d in ds) + f" / {_f(d0['sgbm_table_rms_mm'], 0)} | "
              + " / ".join(_f(d.get("instr_table_rms_06_mm"), 1) for d in ds)
              + f" / {_f(d0.get('sgbm_table_rms_06_mm'), 1)} | {_f(d0.get('table_depth_m'), 2)} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tags", nargs="+")
    ap.add_argument("--dir", type=Path, default=Path.home() / ".cache" / "instr" / "eval")
    ap.add_argument("--detail", action="store_true", help="the model card's detailed tables (first tag shipped)")
    args = ap.parse_args(argv)
    if args.detail:
        detail(args.tags, args.dir)
        return 0
    for split, sensor in SETS:
        rows = [row(tag, res) for tag, res in _results(args.tags, args.dir, split, sensor)]
        if not rows:
            continue
        print(f"\n{split} / {sensor}\n")
        print("| weights | input | mIoU / F1 | baseline | boundary F | min surface margin | false / frame "
              "| EPE / SGBM px | table RMS / SGBM mm | at 0.6 m / SGBM mm |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
