"""INSTR's disparity on real pairs against SGBM's confident pixels, and where their order differs.

    python benchmarks/real_set.py --out ~/.cache/instr/real
    python benchmarks/real_disparity.py --data ~/.cache/instr/real [--sensor oakd] [--weights lite]

Real pairs have no gt depth, so SGBM (3-way, left-right checked, speckle-filtered: the pixels it
answers; both views padded on the left, so its search range does not blank the left columns) is the
reference where it answers. Per pair and pooled over the pairs: the median relative
difference |d - d_sgbm| / d_sgbm and the Spearman rank correlation, for the read's disparity and the
network's own (before the refinement). Then where the order is lost: the same figures split by SGBM's
disparity (depth), by the image band (the left border a right view cannot match, the edges outside the
rectified image's valid region), by texture (gradient magnitude), by labelled objects against the rest, by whether the photometric
search found the match, and, in the farthest quarter, by whether the network's disparity lay within
the search's reach of SGBM's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch
from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from instr.eval.baseline import padded_sgbm  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402

VALID = (0.0417, 0.9547)  # stereodemo's OAK-D left_image_rect_normalized: rows from 4.17 %, columns to 95.47 %


def figures(d: np.ndarray, ref: np.ndarray) -> tuple[float, float, int]:
    """(median relative difference, Spearman rho, pixels) over the pixels given."""
    if len(ref) < 50:
        return float("nan"), float("nan"), len(ref)
    rel = float(np.median(np.abs(d - ref) / ref))
    return rel, float(spearmanr(d, ref).statistic), len(ref)


def pair_pixels(predictor: Predictor, frame, max_disparity: int) -> dict[str, np.ndarray]:
    """Per SGBM-confident pixel: the read's and the network's disparity, SGBM's, and what splits them."""
    predictor.set_stereo_pair(frame.left, frame.right, frame.camera)
    sg = padded_sgbm(frame.left, frame.right, max_disparity)  # padded: the left columns are searched too
    h, w = sg.shape
    border = frame.camera.fx * frame.camera.baseline / 1.0  # a point 1 m away leaves the right view here
    ok = sg > 0
    gray = cv2.cvtColor(frame.left, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grad = np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3))
    rows, cols = np.mgrid[:h, :w]
    band = np.full((h, w), "inside", object)
    band[cols < border] = "left border (no right match possible)"
    band[(rows < VALID[0] * h) | (cols > VALID[1] * w)] = "outside the valid rectangle"
    objects = frame.gt > 0 if frame.gt is not None else np.zeros((h, w), bool)
    matched = predictor.matched_pixels()
    matched = np.zeros((h, w), bool) if matched is None else matched
    return {"read": predictor.disparity()[ok], "network": predictor.network_disparity()[ok], "sgbm": sg[ok],
            "grad": cv2.GaussianBlur(grad, (7, 7), 0)[ok], "band": band[ok], "object": objects[ok],
            "matched": matched[ok]}


def split_rows(px: dict[str, np.ndarray], radius: int) -> list[tuple[str, np.ndarray]]:
    """(name, pixel mask) for every split of the pooled pixels; radius: the photometric search's (px)."""
    out = [("all SGBM-confident pixels", np.ones(len(px["sgbm"]), bool))]
    edges = np.quantile(px["sgbm"], [0, 0.25, 0.5, 0.75, 1.0])
    for lo, hi in zip(edges[:-1], edges[1:]):
        out.append((f"SGBM disparity {lo:.1f}-{hi:.1f} px", (px["sgbm"] >= lo) & (px["sgbm"] <= hi)))
    for name in ("inside", "left border (no right match possible)", "outside the valid rectangle"):
        out.append((f"band: {name}", px["band"] == name))
    g = np.quantile(px["grad"], [1 / 3, 2 / 3])
    out += [("texture: weakest third", px["grad"] < g[0]), ("texture: middle third", (px["grad"] >= g[0]) & (px["grad"] < g[1])),
            ("texture: strongest third", px["grad"] >= g[1])]
    out += [("labelled objects", px["object"]), ("the rest", ~px["object"])]
    out += [("the photometric search found the match", px["matched"]),
            ("the search found none: the planes or the network fill them", ~px["matched"])]
    far = px["sgbm"] < edges[1]  # the farthest quarter
    off = np.abs(px["network"] - px["sgbm"])
    out += [(f"farthest quarter, the network within {radius} px of SGBM", far & (off <= radius)),
            (f"farthest quarter, the network more than {radius} px off (beyond the search)", far & (off > radius))]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="the real set's root (benchmarks/real_set.py)")
    ap.add_argument("--sensor", default="oakd")
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-disparity", type=int, default=128,
                    help="SGBM's search range in px (128: down to 0.26 m on the OAK-D)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    predictor = Predictor.load(args.weights)
    ds = StiosDataset(args.data, args.sensor)
    pooled: dict[str, list[np.ndarray]] = {}
    print("| pair | SGBM pixels | read: median rel. diff | read: Spearman | network: median rel. diff | network: Spearman |")
    print("|---|---|---|---|---|---|")
    per_pair = []
    for ref in ds.frames:
        frame = ds.load(ref)
        px = pair_pixels(predictor, frame, args.max_disparity)
        for k, v in px.items():
            pooled.setdefault(k, []).append(v)
        r_rel, r_rho, n = figures(px["read"], px["sgbm"])
        n_rel, n_rho, _ = figures(px["network"], px["sgbm"])
        per_pair.append((r_rel, r_rho, n_rel, n_rho))
        print(f"| {ref.surface} | {n} | {r_rel:.3f} | {r_rho:.3f} | {n_rel:.3f} | {n_rho:.3f} |", flush=True)
    med = np.nanmedian(np.asarray(per_pair), axis=0)
    print(f"| median of the pairs | | {med[0]:.3f} | {med[1]:.3f} | {med[2]:.3f} | {med[3]:.3f} |")
    px = {k: np.concatenate(v) for k, v in pooled.items()}
    print("\nPooled over the pairs, split by where the pixel is:\n")
    print("| pixels | share | read: median rel. diff | read: Spearman | network: Spearman |\n|---|---|---|---|---|")
    for name, m in split_rows(px, predictor.refine.radius if predictor.refine is not None else 0):
        rel, rho, n = figures(px["read"][m], px["sgbm"][m])
        _, nrho, _ = figures(px["network"][m], px["sgbm"][m])
        print(f"| {name} | {100 * n / len(m):.0f}% | {rel:.3f} | {rho:.3f} | {nrho:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
