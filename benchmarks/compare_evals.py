"""Side-by-side tables of `make eval` results (JSON written by `instr eval --json`), one row per tag.

    python benchmarks/compare_evals.py TAG [TAG ...] [--dir ~/.cache/instr/eval]

For each evaluated set and sensor (files TAG_<set>_<sensor>.json): mIoU / F1, the classical
baseline's mIoU / F1 from the same run, boundary F, the smallest per-surface margin over the
baseline, non-object instances per frame, disparity EPE on object pixels beside SGBM's, and the
table plane's RMS residual. Markdown, so rows can go into the model card as they are.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

SETS = [("val", "rc_visard"), ("val", "zed"), ("domain2", "rc_visard"), ("domain2", "zed"),
        ("demo", "rc_visard"), ("demo", "zed")]


def row(tag: str, res: dict) -> str:
    """One markdown table row for one tag's result on one set and sensor."""
    base = res.get("baseline", {})
    margins = [s["miou"] - base["per_surface"][k]["miou"] for k, s in res["per_surface"].items()
               if k in base.get("per_surface", {})]
    d = res.get("disparity", {})
    size = "x".join(str(v) for v in res.get("input_size", [])) or "?"

    def f(v: float | None, nd: int = 1) -> str:
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"

    return (f"| {tag} | {size} | {f(res['miou'])} / {f(res['f1'])} | {f(base.get('miou'))} / {f(base.get('f1'))} "
            f"| {f(res['uois']['boundary_f'])} | {f(min(margins) if margins else None)} "
            f"| {f(res.get('num_false'), 2)} | {f(d.get('instr_epe'), 2)} / {f(d.get('sgbm_epe'), 2)} "
            f"| {f(d.get('instr_table_rms_mm'), 0)} / {f(d.get('sgbm_table_rms_mm'), 0)} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tags", nargs="+")
    ap.add_argument("--dir", type=Path, default=Path.home() / ".cache" / "instr" / "eval")
    args = ap.parse_args(argv)
    for split, sensor in SETS:
        rows = [row(tag, json.loads(p.read_text())) for tag in args.tags
                if (p := args.dir / f"{tag}_{split}_{sensor}.json").exists()]
        if not rows:
            continue
        print(f"\n{split} / {sensor}\n")
        print("| weights | input | mIoU / F1 | baseline | boundary F | min surface margin | false / frame "
              "| EPE / SGBM px | table RMS / SGBM mm |")
        print("|---|---|---|---|---|---|---|---|---|")
        print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
