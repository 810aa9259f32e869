"""The training log: one CSV row per step (loss terms, throughput, validation when it ran), and its plot.

The CSV lives beside the run's checkpoint and is appended at every checkpoint save, after the
checkpoint is written; on resume, rows past the checkpoint's step (written by a run that died
between the two) are dropped, so the log always matches what the checkpoint has seen.
"""

from __future__ import annotations

import csv
import math
import statistics
from pathlib import Path

# lr: the base rate; lr_backbone: the backbone levels' (``--backbone-lr-scale`` times it), when it differs
COLUMNS = ["step", "loss", "mask", "disp", "lr", "lr_backbone", "pairs_per_s", "wall_s", "val_miou", "val_f1",
           "val_epe"]


def read_log(path: str | Path) -> list[dict[str, float]]:
    """Rows as floats; empty cells (no validation at that step) are left out of the row."""
    path = Path(path)
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(f)]


def _write(path: Path, rows: list[dict[str, float]], mode: str, columns: list[str] = COLUMNS) -> None:
    with path.open(mode, newline="") as f:
        w = csv.DictWriter(f, columns, extrasaction="ignore")
        if mode == "w":
            w.writeheader()
        w.writerows(rows)


def truncate_log(path: str | Path, step: int) -> None:
    """Drop rows after ``step`` (called on resume from a checkpoint at that step)."""
    path = Path(path)
    rows = read_log(path)
    if rows and rows[-1]["step"] > step:
        _write(path, [r for r in rows if r["step"] <= step], "w")


def append_log(path: str | Path, rows: list[dict[str, float]]) -> None:
    """Append rows, writing the header first when the file is new."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_file() and path.stat().st_size:  # the file's own columns (a log begun before a column existed)
        with path.open(newline="") as f:
            header = next(csv.reader(f), None) or COLUMNS
        _write(path, rows, "a", header)
    else:
        _write(path, rows, "w")


def _smooth(values: list[float], k: int) -> list[float]:
    """Trailing median over k rows: single outlier batches do not hide the trend."""
    return [statistics.median(values[max(0, i - k + 1) : i + 1]) for i in range(len(values))]


def plot_log(csv_path: str | Path, png_path: str | Path, title: str = "") -> Path:
    """Loss terms (trailing median over 50 steps) and, where the log has them, validation mIoU / F1
    / disparity EPE against step. A log without disparity or validation columns (the mask
    refiner's) gets its loss alone, on one panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not Path(csv_path).is_file():
        raise FileNotFoundError(f"no training log at {csv_path} (instr train writes RUN/log.csv)")
    rows = read_log(csv_path)
    if not rows:
        raise ValueError(f"{csv_path}: no rows to plot")
    steps = [r["step"] for r in rows]
    gap = float(statistics.median(b - a for a, b in zip(steps, steps[1:]))) if len(steps) > 1 else 1.0
    window = max(1, round(50 / max(gap, 1.0)))  # rows covering 50 steps: logs are written every step or every N
    val = [r for r in rows if "val_miou" in r]
    has_disp = any(math.isfinite(r.get("disp", float("nan"))) for r in rows)
    fig, axes = plt.subplots(1, 2 if val else 1, figsize=(11, 4) if val else (6, 4), squeeze=False)
    ax_loss = axes[0, 0]
    series = ((("mask", "mask (dice, summed over the decoder layers)"), ("disp", "disparity (Huber px, all estimates)"))
              if has_disp else (("loss", "loss"),))
    for key, label in series:
        ax_loss.plot(steps, _smooth([r.get(key, float("nan")) for r in rows], window), label=label)
    ax_loss.set_yscale("log")
    ax_loss.set_xlabel("step")
    ax_loss.set_title("training loss (median of 50 steps)" if window > 1 else
                      f"training loss (each point: the mean of {gap:g} steps)")
    ax_loss.legend()
    if val:
        ax_val = axes[0, 1]
        vs = [r["step"] for r in val]
        ax_val.plot(vs, [r["val_miou"] for r in val], "o-", label="val mIoU %")
        ax_val.plot(vs, [r["val_f1"] for r in val], "s-", label="val F1 %")
        if any("val_epe" in r for r in val):
            ax_epe = ax_val.twinx()
            ax_epe.plot(vs, [r.get("val_epe", float("nan")) for r in val], "^--", color="tab:red",
                        label="val disparity EPE px")
            ax_epe.set_ylabel("EPE px (640-px width)", color="tab:red")
            ax_epe.legend(loc="upper right")
        ax_val.legend(loc="upper left")
        ax_val.set_xlabel("step")
        ax_val.set_title("validation (in-training, 48 frames)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=90)
    plt.close(fig)
    return png_path
