"""The network's reads of rendered TRAINING-split frames, saved once, so a change to the disparity
refinement can be scored in seconds a frame instead of re-running the network.

    python benchmarks/saved_reads.py save ~/.cache/instr/tune [~/.cache/instr/tune2 ...] --out DIR
        [--weights lite] [--threads 2]
    python benchmarks/saved_reads.py score DIR

``save`` runs the weights' default read once per frame (``Predictor.set_stereo_pair``) and writes
one ``NNN_<sensor>.npz`` per frame: the views, the network's disparity at the image's size
(``PairDisparity.network``), the pixels no mask claims (``Predictor.unclaimed_pixels``), the
instances the objects' planes read first (``Predictor.network_instances``) and the final ones
(``Predictor.instances``, which the mask refiner made from the first completion), the gt
disparity and ids, and the shipped disparity. ``score`` refines each saved read again
(``refine``: a ``PairDisparity`` over the saved arrays, so the shipped code) and prints, per
sensor, the frame means of the object and background EPE, the refinement's median time, and how
far it is from the saved shipped disparity (0 unless the code changed). A prototype imports
``load`` and ``refine``, swaps a step, and scores it the same way; the final masks stay the saved
ones (a change to the first completion would move them a little through the mask refiner). The
reads belong to the weights and read settings they were saved with. Never save validation or
held-out frames.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from labelled_frames import labelled_frames, refining_predictor  # noqa: E402

from instr.read.pair_disparity import PairDisparity  # noqa: E402
from instr.read.photometric import RefineSettings  # noqa: E402


def save(roots: list[str], out: Path, weights: str, threads: int) -> None:
    """One npz per labelled frame of ``roots`` in ``out`` (see the module docstring)."""
    pred = refining_predictor(weights, threads)
    out.mkdir(parents=True, exist_ok=True)
    for i, (sensor, fr, gt) in enumerate(labelled_frames(roots)):
        pred.set_stereo_pair(fr.left, fr.right, fr.camera)
        pair = pred._disparities
        assert pair is not None
        np.savez_compressed(out / f"{i:03d}_{sensor}.npz", left=pair.left, right=pair.right, network=pair.network(),
                            background=pred.unclaimed_pixels(), instances=pred.network_instances(),
                            final=pred.instances().instances, gt=gt.astype(np.float32), gt_ids=fr.gt,
                            shipped=pred.disparity())
        print(f"saved {i:03d} {sensor}", flush=True)


def load(folder: Path) -> Iterator[tuple[str, dict[str, np.ndarray]]]:
    """(sensor, the saved arrays) for each saved read in ``folder``, in file order."""
    for path in sorted(folder.glob("*.npz")):
        yield path.stem.split("_", 1)[1], dict(np.load(path))


def refine(read: dict[str, np.ndarray], settings: RefineSettings = RefineSettings()) -> np.ndarray:
    """The refined disparity (H, W) px of one saved read: ``PairDisparity.disparity`` over it."""
    network = read["network"]
    pair = PairDisparity(torch.from_numpy(network)[None, None], None, None, 1.0, network.shape, read["left"],
                         read["right"], settings, lambda: read["background"], lambda: read["instances"],
                         lambda: read["final"])
    return pair.disparity()


def score(folder: Path) -> None:
    """Per sensor: object EPE, background EPE, max |refine - saved shipped| px, median ms."""
    rows: dict[str, list[tuple[float, float, float, float]]] = defaultdict(list)
    for sensor, read in load(folder):
        t0 = time.perf_counter()
        disparity = refine(read)
        ms = 1000 * (time.perf_counter() - t0)
        gt, ids = read["gt"], read["gt_ids"]
        err = np.abs(disparity - gt)
        objects, background = (ids > 0) & (gt > 0), (ids == 0) & (gt > 0)
        rows[sensor].append((float(err[objects].mean()), float(err[background].mean()),
                             float(np.abs(disparity - read["shipped"]).max()), ms))
    print(f"{'sensor':<10}{'frames':>7}{'obj EPE':>9}{'bg EPE':>8}{'off saved':>10}{'ms':>6}")
    for sensor, vals in rows.items():
        a = np.array(vals)
        print(f"{sensor:<10}{len(a):>7}{a[:, 0].mean():>9.3f}{a[:, 1].mean():>8.3f}{a[:, 2].max():>10.3g}"
              f"{np.median(a[:, 3]):>6.0f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("save")
    s.add_argument("roots", nargs="+")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--weights", default="lite")
    s.add_argument("--threads", type=int, default=2)
    c = sub.add_parser("score")
    c.add_argument("folder", type=Path)
    args = ap.parse_args()
    if args.command == "save":
        save(args.roots, args.out, args.weights, args.threads)
    else:
        score(args.folder)


if __name__ == "__main__":
    main()
