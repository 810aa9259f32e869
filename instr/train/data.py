"""Training samples from a STIOS-layout folder or rendered on the fly in DataLoader workers."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from instr.camera import Camera
from instr.model.correlation import TRAIN_BASELINE, TRAIN_FOCAL
from instr.model.preprocess import preprocess
from instr.stios import StiosDataset
from instr.synth.generate import random_camera, render_frame
from instr.train.augment import augment_view

FB_TRAIN = TRAIN_FOCAL * TRAIN_BASELINE
# Targets above this (training-camera px at 640 width; both presets search up to ~240-256 px there)
# are left out of the loss: a camera a few cm from a surface gave targets of ~1750 px whose Huber
# terms swamped whole batches (seen as jumps in the training curve at steps 459, 1322, 2535).
MAX_TARGET_DISPARITY = 256.0


def training_disparity(depth: np.ndarray) -> np.ndarray:
    """What the network regresses for a depth (m > 0): the training camera's disparity at 640-px
    width, 35.174 / z, with depth capped at 10 m."""
    return FB_TRAIN / np.minimum(depth, 10.0)


def make_sample(left: np.ndarray, right: np.ndarray, gt: np.ndarray, depth: np.ndarray | None,
                camera: Camera, size: tuple[int, int], rng: np.random.Generator | None) -> dict[str, torch.Tensor]:
    """Resize to the network size and build tensors. The disparity target is the training camera's
    disparity at 640-px width for the true depth (35.174 / z), which is what an intrinsics-adapted
    network regresses; ``ratio`` (f*b / f_t*b_t) drives the per-sample correlation range."""
    h, w = size
    if rng is not None:
        left, right = augment_view(left, rng), augment_view(right, rng)
    if gt.shape != (h, w):
        gt = cv2.resize(gt, (w, h), interpolation=cv2.INTER_NEAREST)
    disp = np.zeros((h, w), np.float32)
    if depth is not None:
        if depth.shape != (h, w):
            depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        valid = depth > FB_TRAIN / MAX_TARGET_DISPARITY
        disp[valid] = training_disparity(depth[valid])
    return {
        "left": preprocess(left, size)[0],
        "right": preprocess(right, size)[0],
        "segmap": torch.from_numpy(gt.astype(np.int64)),
        "disparity": torch.from_numpy(disp)[None],
        "ratio": torch.tensor(camera.focal_640 * camera.baseline / FB_TRAIN, dtype=torch.float64),
    }


def largest_objects(gt: np.ndarray, count: int | None) -> np.ndarray:
    """The gt with only its ``count`` largest objects (None: all): the loss matches each object to one of
    the network's queries, so a frame may hold no more objects than it has queries. The smaller ones
    become background."""
    ids, areas = np.unique(gt[gt > 0], return_counts=True)
    if count is None or len(ids) <= count:
        return gt
    keep = ids[np.argsort(-areas, kind="stable")[:count]]
    return np.where(np.isin(gt, keep), gt, 0).astype(gt.dtype)


class StiosTrainSet(Dataset):
    """Frames of a STIOS-layout root with gt (frames without gt are skipped); at most ``max_objects``
    objects a frame (its largest)."""

    def __init__(self, root: str | Path, size: tuple[int, int], augment: bool = True, seed: int = 0,
                 max_objects: int | None = None):
        self.ds = StiosDataset(root)
        self.refs = [f for f in self.ds.frames if f.gt is not None]
        self.size, self.augment, self.seed, self.max_objects = size, augment, seed, max_objects
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.refs)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        frame = self.ds.load(self.refs[i])
        rng = np.random.default_rng((self.seed, self.epoch, i)) if self.augment else None
        assert frame.gt is not None
        gt = largest_objects(frame.gt, self.max_objects)
        return make_sample(frame.left, frame.right, gt, frame.depth, frame.camera, self.size, rng)


class RenderedStream(IterableDataset):
    """Endless freshly rendered frames; each (rank, worker) renders its own seeds."""

    def __init__(self, size: tuple[int, int], seed: int = 0, rank: int = 0, augment: bool = True):
        self.size, self.seed, self.rank, self.augment = size, seed, rank, augment

    def __iter__(self):
        info = get_worker_info()
        worker = info.id if info else 0
        k = 0
        while True:
            s = ((self.seed * 97 + self.rank) * 31 + worker) * 10_000_019 + k
            rng = np.random.default_rng(s)
            cam = random_camera(rng, self.size[1], self.size[0])
            fr = render_frame(s, cam)
            yield make_sample(fr.left, fr.right, fr.gt, fr.depth, cam, self.size, rng if self.augment else None)
            k += 1


class MixedStream(IterableDataset):
    """A user's labelled frames with rendered training frames replayed among them (``replay``: the
    share of rendered samples), so fine-tuning on a few real scenes does not forget the rest. The
    labelled frames come in a fresh shuffled order each pass, augmented; each (rank, worker) draws
    its own seeds."""

    def __init__(self, labelled: StiosTrainSet, replay: float, seed: int = 0, rank: int = 0):
        self.labelled, self.replay, self.seed, self.rank = labelled, float(replay), seed, rank

    def __iter__(self):
        info = get_worker_info()
        worker = info.id if info else 0
        base = ((self.seed * 97 + self.rank) * 31 + worker) * 10_000_019
        rng = np.random.default_rng(base)
        order: list[int] = []
        k = 0
        while True:
            if self.replay > 0 and rng.random() < self.replay:
                s = base + 5_000_003 + k
                r = np.random.default_rng(s)
                cam = random_camera(r, self.labelled.size[1], self.labelled.size[0])
                fr = render_frame(s, cam)
                yield make_sample(fr.left, fr.right, fr.gt, fr.depth, cam, self.labelled.size, r)
            else:
                if not order:
                    order = list(rng.permutation(len(self.labelled)))
                i = int(order.pop())
                frame = self.labelled.ds.load(self.labelled.refs[i])
                assert frame.gt is not None
                gt = largest_objects(frame.gt, self.labelled.max_objects)
                yield make_sample(frame.left, frame.right, gt, frame.depth, frame.camera, self.labelled.size,
                                  np.random.default_rng((base, k)))
            k += 1
