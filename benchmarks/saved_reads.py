"""The network's reads of rendered TRAINING-split frames, saved once, so a change to the disparity
refinement can be scored in seconds a frame instead of re-running the network.

    python benchmarks/saved_reads.py save ~/.cache/instr/tune [~/.cache/instr/tune2 ...] --out DIR
        [--weights lite] [--threads 2]
    python benchmarks/saved_reads.py score DIR

``save`` runs the weights' default read once per frame (``Predictor.set_stereo_pair``) and writes
one ``NNN_<sensor>.npz`` per frame: the grey views, the network's disparity at the image's size
(``PairDisparity.network``), the pixels no mask claims (``Predictor.unclaimed_pixels``), the
instances the objects' planes read (``Predictor.network_instances``), the gt disparity and ids,
and the shipped refinement's disparity. ``score`` re-runs the refinement (``refine``: the search,
the background planes, the objects' planes, as ``PairDisparity.disparity`` chains them) on each
saved read and prints, per sensor, the frame means of the object and background EPE and the
refinement's median time, and how far it is from the saved shipped disparity (0 unless the code
changed). A prototype imports ``load`` and ``refine``, swaps a step, and scores it the same way.
The reads belong to the weights and read settings they were saved with. Never save validation or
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from labelled_frames import labelled_frames, refining_predictor  # noqa: E402

from instr.background_planes import complete_background  # noqa: E402
from instr.object_planes import complete_objects  # noqa: E402
from instr.photometric import RefineSettings, search_disparity, to_gray  # noqa: E402


def save(roots: list[str], out: Path, weights: str, threads: int) -> None:
    """One npz per labelled frame of ``roots`` in ``out`` (see the module docstring)."""
    pred = refining_predictor(weights, threads)
    out.mkdir(parents=True, exist_ok=True)
    for i, (sensor, fr, gt) in enumerate(labelled_frames(roots)):
        pred.set_stereo_pair(fr.left, fr.right, fr.camera)
        pair = pred._disparities
        assert pair is not None
        np.savez_compressed(out / f"{i:03d}_{sensor}.npz", left=to_gray(pair.left), right=to_gray(pair.right),
                            network=pair.network(), background=pred.unclaimed_pixels(),
                            instances=pred.network_instances(), gt=gt.astype(np.float32), gt_ids=fr.gt,
                            shipped=pred.disparity())
        print(f"saved {i:03d} {sensor}", flush=True)


def load(folder: Path) -> Iterator[tuple[str, dict[str, np.ndarray]]]:
    """(sensor, the saved arrays) for each saved read in ``folder``, in file order."""
    for path in sorted(folder.glob("*.npz")):
        yield path.stem.split("_", 1)[1], dict(np.load(path))


def refine(read: dict[str, np.ndarray], settings: RefineSettings = RefineSettings()) -> np.ndarray:
    """The refined disparity (H, W) px of one saved read, as ``PairDisparity.disparity`` computes it."""
    left, right, network = read["left"], read["right"], read["network"]
    found = search_disparity(left, right, network, settings.radius, settings)
    disparity = found.refined
    if settings.planes:
        disparity, _ = complete_background(left, right, network, found, read["background"], settings)
    if settings.object_planes:
        disparity, _ = complete_objects(disparity, found.accepted, read["instances"], settings, (left, right))
    return disparity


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
