"""Fine-tuning on k labelled frames, scored on frames no run has seen: the model card's table and curve.

    python benchmarks/finetune_curve.py --pool POOL --heldout ROOT --val ROOT --sensor rc_visard \
        --ks 4,12,36 --minutes 15 --work DIR

For each k, the first k labelled frames of POOL (gt masks only, no depth: what the annotator writes)
are laid out as a STIOS folder, ``instr finetune`` trains the shipped weights on them for --minutes,
and ``instr eval`` scores the weights it wrote on --heldout (each surface; the table names the one
given with --surface) and on --val (what is forgotten). The shipped weights are scored once beside
them, with the classical baseline. Every step leaves its files in --work and is skipped when they are
there, so an interrupted run continues where it stopped. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
INSTR = [sys.executable, "-m", "instr.cli"]


def labelled(pool: Path, sensor: str) -> list[tuple[Path, str]]:
    """(surface folder, frame stem) of every frame with a gt PNG, surfaces in order."""
    out = []
    for surface in sorted((pool / sensor).glob("*/")):
        for gt in sorted((surface / "gt").glob("*.png")):
            out.append((surface, gt.stem))
    return out


def lay_out(frames: list[tuple[Path, str]], sensor: str, dest: Path) -> None:
    """The frames as one STIOS surface of links (left, right, gt; no depth), with the sensor's camera."""
    target = dest / sensor / "labelled"
    for sub in ("left_rgb", "right_rgb", "gt"):
        (target / sub).mkdir(parents=True, exist_ok=True)
    for i, (surface, stem) in enumerate(frames):
        for sub in ("left_rgb", "right_rgb", "gt"):
            link = target / sub / f"{i:02d}.png"
            if not link.exists():
                link.symlink_to((surface / sub / f"{stem}.png").resolve())
    cam = frames[0][0].parent / "camera.yaml"
    if cam.exists() and not (dest / sensor / "camera.yaml").exists():
        (dest / sensor / "camera.yaml").symlink_to(cam.resolve())


def run(args: list[str], log: Path) -> None:
    with open(log, "w") as f:
        res = subprocess.run([*INSTR, *args], stdout=f, stderr=subprocess.STDOUT, cwd=ROOT)
    if res.returncode != 0:
        sys.exit(f"{' '.join(args[:1])} failed (exit {res.returncode}): see {log}")


def evaluate(weights: str, data: Path, sensor: str, out: Path) -> dict:
    if not out.exists():
        run(["eval", "--data", str(data), "--sensor", sensor, "--weights", weights, "--no-sgbm",
             "--json", str(out)], out.with_suffix(".txt"))
    return json.loads(out.read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pool", type=Path, required=True, help="labelled frames to fine-tune on (first k)")
    ap.add_argument("--heldout", type=Path, required=True, help="a STIOS root no run trains on")
    ap.add_argument("--surface", default=None, help="the held-out surface the table reports (default: all)")
    ap.add_argument("--val", type=Path, required=True, help="the validation root (what is forgotten)")
    ap.add_argument("--sensor", default="rc_visard")
    ap.add_argument("--ks", default="4,12,36", help="labelled frames per run")
    ap.add_argument("--minutes", type=float, default=15.0, help="each run's time budget")
    ap.add_argument("--work", type=Path, required=True, help="where runs, weights and scores go")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    pool = labelled(args.pool, args.sensor)

    def scores(res: dict, base: bool = False) -> str:
        part = res["per_surface"][args.surface] if args.surface else res
        if base:
            part = res["baseline"]["per_surface"][args.surface] if args.surface else res["baseline"]
        return f"{part['miou']:.1f} / {part['f1']:.1f}"

    rows = []
    shipped_h = evaluate("lite", args.heldout, args.sensor, args.work / "shipped_heldout.json")
    shipped_v = evaluate("lite", args.val, args.sensor, args.work / "shipped_val.json")
    rows.append(("shipped", scores(shipped_h), scores(shipped_v)))
    for k in (int(x) for x in args.ks.split(",")):
        if k > len(pool):
            sys.exit(f"the pool holds {len(pool)} labelled frames, fewer than k = {k}")
        data = args.work / f"k{k}"
        lay_out(pool[:k], args.sensor, data)
        weights = args.work / f"k{k}.pt"
        if not weights.exists():
            run(["finetune", "--data", str(data), "--out", str(weights), "--minutes", str(args.minutes)],
                args.work / f"k{k}_finetune.txt")
        h = evaluate(str(weights), args.heldout, args.sensor, args.work / f"k{k}_heldout.json")
        v = evaluate(str(weights), args.val, args.sensor, args.work / f"k{k}_val.json")
        rows.append((f"fine-tuned on {k} frames, {args.minutes:g} min", scores(h), scores(v)))
    rows.append(("classical baseline", scores(shipped_h, base=True), scores(shipped_v, base=True)))
    where = f"{args.heldout.name} {args.sensor}" + (f" {args.surface}" if args.surface else "")
    print(f"| weights | {where}: mIoU / F1 | validation {args.sensor}: mIoU / F1 |")
    print("|---|---|---|")
    for name, h, v in rows:
        print(f"| {name} | {h} | {v} |")


if __name__ == "__main__":
    main()
