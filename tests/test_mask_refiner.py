"""The mask refiner: the identity before training, learns what a coarse mask misses, travels in
our checkpoints, and the predictor's default read (only it) goes through it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from instr.checkpoint import CheckpointError, safe_torch_load
from instr.predictor import Predictor
from instr.read.mask_refiner import REFINER_KEY, MaskRefiner, PairFeatures, crop_box, refine_probabilities, refiner_entry
from instr.train.log import append_log, plot_log, read_log
from instr.train.refiner import crops, score, train


def _disk_frame(seed: int, size: tuple[int, int] = (96, 128)) -> dict:
    """A textured table with one disk standing 20% nearer; the coarse mask is the disk shrunk by
    5 px with a soft edge, so it misses the disk's rim (as stride-4 masks miss object borders)."""
    rng = np.random.default_rng(seed)
    h, w = size
    yy, xx = np.mgrid[:h, :w]
    cy, cx, r = rng.uniform(35, h - 35), rng.uniform(35, w - 35), rng.uniform(14, 22)
    dist = np.hypot(yy - cy, xx - cx)
    disk = dist <= r
    rgb = rng.integers(60, 110, (h, w, 3)).astype(np.uint8)
    rgb[disk] = rng.integers(150, 230, 3).astype(np.uint8)
    disparity = np.where(disk, 24.0, 20.0).astype(np.float32)
    coarse = 1.0 / (1.0 + np.exp((dist - (r - 5.0)) / 1.5))
    probs = torch.from_numpy(np.stack([coarse, np.zeros_like(coarse)])).float()
    gt = disk.astype(np.uint8)
    pair = PairFeatures.from_numpy(rgb, disparity, None, size)
    return {"key": f"synth/s/{seed}", "probs": probs.half(), "pair": pair, "gt": gt, "gt_half": gt}


def test_a_fresh_refiner_returns_its_input():
    frame = _disk_frame(0)
    probs = frame["probs"].float()
    out = refine_probabilities(MaskRefiner(), probs, frame["pair"])
    assert out.shape == probs.shape
    assert torch.allclose(out, probs, atol=4e-4)  # the logit is clipped at +-8: sigmoid(8) = 0.99966
    y0, y1, x0, x1 = crop_box(probs[0] >= 0.5)
    assert y0 > 0 and x0 > 0 and y1 < 96 and x1 < 128  # only a crop around the mask is refined
    holes = np.full((96, 128), np.nan, np.float32)  # a disparity map with no valid pixel
    blind = PairFeatures.from_numpy(np.zeros((96, 128, 3), np.uint8), holes, None, (96, 128))
    assert torch.isfinite(refine_probabilities(MaskRefiner(), probs, blind)).all()


def test_training_recovers_the_rim_a_coarse_mask_misses(tmp_path):
    frames = [_disk_frame(s) for s in range(24)]
    held = [_disk_frame(100 + s) for s in range(8)]
    samples = [c for fr in frames for c in crops(fr)]
    assert len(samples) == len(frames)  # one active query per frame; the empty one is left alone
    before = score(held, None)["miou"]
    refiner = train(samples, steps=150, batch=8, lr=3e-3, log_every=50, log_csv=tmp_path / "log.csv")
    after = score(held, refiner)["miou"]
    assert before < 75 and after > 90, (before, after)
    log = read_log(tmp_path / "log.csv")
    assert [r["step"] for r in log] == [50, 100, 150] and log[-1]["loss"] < log[0]["loss"]
    import cv2

    png = cv2.imread(str(plot_log(tmp_path / "log.csv", tmp_path / "curve.png")))
    assert png is not None and png.shape[1] < 700  # its loss alone: one panel, no empty validation axes


def test_an_interrupted_training_run_resumes_where_it_stopped(tmp_path, monkeypatch):
    import instr.train.refiner as tr

    samples = [c for fr in (_disk_frame(s) for s in range(6)) for c in crops(fr)]
    kw = {"steps": 8, "batch": 4, "log_every": 2, "save_every_s": 0.0}
    whole = train(samples, resume=tmp_path / "whole.pt", **kw)
    calls, real_loss = [], tr.loss_fn

    def dying_loss(*args):
        calls.append(1)
        if len(calls) == 6:  # the state was last written after step 4
            raise KeyboardInterrupt
        return real_loss(*args)

    monkeypatch.setattr(tr, "loss_fn", dying_loss)
    with pytest.raises(KeyboardInterrupt):
        train(samples, resume=tmp_path / "run.pt", log_csv=tmp_path / "log.csv", **kw)
    monkeypatch.setattr(tr, "loss_fn", real_loss)
    assert torch.load(tmp_path / "run.pt", weights_only=False)["step"] == 4
    append_log(tmp_path / "log.csv", [{"step": 6, "loss": 1.0}])  # logged after the state was last written
    resumed = train(samples, resume=tmp_path / "run.pt", log_csv=tmp_path / "log.csv", **kw)
    for a, b in zip(whole.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)  # the same batches in the same order: the same weights
    assert [r["step"] for r in read_log(tmp_path / "log.csv")] == [2, 4, 6, 8]
    other = train(samples, resume=tmp_path / "run.pt", **{**kw, "steps": 4})  # other settings: afresh
    assert not torch.equal(other.out.weight, resumed.out.weight)


def test_the_refiner_travels_in_our_checkpoints(lite_checkpoint, tmp_path):
    refiner = MaskRefiner()
    torch.nn.init.normal_(refiner.out.weight)
    payload = safe_torch_load(lite_checkpoint)
    payload[REFINER_KEY] = refiner_entry(refiner)
    path = tmp_path / "with_refiner.pt"
    torch.save(payload, path)
    p = Predictor.load(path)
    assert p.mask_refiner is not None
    assert torch.equal(p.mask_refiner.out.weight, refiner.out.weight)
    assert Predictor.load(path, refine_masks=False).mask_refiner is None
    assert Predictor.load(lite_checkpoint).mask_refiner is None
    with pytest.raises(ValueError, match="carries no mask refiner"):  # asked for one it does not have
        Predictor.load(lite_checkpoint, refine_masks=True)
    payload[REFINER_KEY] = {"config": {"width": 8}, "state_dict": refiner.state_dict()}
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="mask_refiner"):
        Predictor.load(path)


def test_the_default_read_goes_through_the_refiner_and_explicit_layers_do_not(lite_checkpoint, stereo_pair):
    left, right = stereo_pair
    plain = Predictor.load(lite_checkpoint, refine=True)
    plain.set_stereo_pair(left, right)
    base = plain.half_probabilities()
    active = torch.nonzero(base.flatten(1).amax(1) >= 0.5).flatten()
    assert active.numel() > 0  # the random weights' masks fire somewhere
    grow = MaskRefiner()
    torch.nn.init.constant_(grow.out.bias, 30.0)  # everything in a query's crop becomes foreground
    p = Predictor.load(lite_checkpoint, refine=True)
    p.mask_refiner = grow
    p.set_stereo_pair(left, right)
    assert p.masks_refined
    half = p.half_probabilities()
    for k in active.tolist():
        y0, y1, x0, x1 = crop_box(base[k] >= 0.5)
        assert bool((half[k, y0:y1, x0:x1] > 0.99).all())
    inactive = [k for k in range(len(base)) if k not in active.tolist()]
    assert torch.equal(half[inactive], base[inactive])
    other = 0 if p.mask_read != 0 else 1
    assert torch.equal(p.half_probabilities(other), plain.half_probabilities(other))  # an explicit layer: unrefined
    full = p.probabilities()
    assert full.shape[-2:] == left.shape[:2] and bool((full >= plain.probabilities() - 1e-6).all())
    assert p.instances(0.0).masks.sum() > plain.instances(0.0).masks.sum()
    p.set_refine(False)  # the refiner reads the refined disparity: without it, no mask refinement
    p.set_stereo_pair(left, right)
    assert not p.masks_refined and torch.equal(p.half_probabilities(), base)


def test_train_refiner_writes_the_weights_with_a_refiner(lite_checkpoint, tmp_path, capsys):
    from instr.camera import Camera
    from instr.checkpoint import save_checkpoint
    from instr.cli import main
    from instr.read.photometric import RefineSettings
    from instr.stios import write_camera, write_frame
    from instr.synth.generate import render_frame
    from instr.weights import load_model

    root = tmp_path / "train_split"
    cam = Camera.preset("rc_visard", 640, 480)
    for i, seed in enumerate((4, 5)):
        fr = render_frame(seed, cam)
        write_frame(root, "rc_visard", "surface_00", f"{i:02d}", fr.left, fr.right, fr.gt, fr.depth)
    write_camera(root, "rc_visard", cam)
    model, config, _ = load_model(lite_checkpoint)
    assert main(["train-refiner", "--data", str(root), "--weights", str(lite_checkpoint), "--out",
                 str(tmp_path / "x.pt"), "--steps", "3"]) == 2  # its disparity is not refined: nothing to read
    assert "refine" in capsys.readouterr().err
    assert main(["eval", "--data", str(root), "--sensor", "rc_visard", "--weights", str(lite_checkpoint),
                 "--refine-masks", "--limit", "1"]) == 2  # asks for a refiner the weights do not carry
    assert "carries no mask refiner" in capsys.readouterr().err
    weights = tmp_path / "refining.pt"
    save_checkpoint(weights, model, {**config, "photometric_refine": RefineSettings().to_config()})
    out, cache, log = tmp_path / "with_refiner.pt", tmp_path / "cache", tmp_path / "log.csv"
    assert main(["train-refiner", "--data", str(root), "--weights", str(weights), "--out", str(out), "--steps", "3",
                 "--cache", str(cache), "--score", str(root), "--log", str(log)]) == 0
    assert "train_split/rc_visard: mIoU / F1" in capsys.readouterr().out
    assert (cache / "train_split_reads.pt").is_file() and log.is_file()
    p = Predictor.load(out)
    assert p.mask_refiner is not None and p.masks_refined
    assert safe_torch_load(out)[REFINER_KEY]["meta"]["steps"] == 3


def test_a_reads_cache_is_used_only_under_its_own_fingerprint(tmp_path, monkeypatch):
    """The cached reads are the predictor's outputs: a cache written by other weights, another
    read or an older read pipeline (an unversioned list, or another ``READS_VERSION``) is read again."""
    import instr.train.refiner as tr

    calls = []

    class Data:  # the one sensor of a STIOS root, without frames on disk
        def __init__(self, root):
            pass

        def sensors(self):
            return ["rc_visard"]

    monkeypatch.setattr(tr, "StiosDataset", Data)
    monkeypatch.setattr(tr, "frame_reads", lambda predictor, root, sensor: calls.append(sensor) or [{"key": len(calls)}])
    cache = tmp_path / "split_reads.pt"
    fp = {"version": tr.READS_VERSION, "weights": "abc"}
    assert tr.cached_reads(None, "split", cache, fp) == [{"key": 1}]
    assert tr.cached_reads(None, "split", cache, fp) == [{"key": 1}] and len(calls) == 1  # from the cache
    assert tr.cached_reads(None, "split", cache, {**fp, "weights": "other"}) == [{"key": 2}]
    assert tr.cached_reads(None, "split", cache, {**fp, "weights": "other"}) == [{"key": 2}] and len(calls) == 2
    torch.save([{"key": "old"}], cache)  # a cache from before fingerprints
    assert tr.cached_reads(None, "split", cache, fp) == [{"key": 3}]
    assert tr.cached_reads(None, "split", cache, {**fp, "version": tr.READS_VERSION + 1}) == [{"key": 4}]


def test_the_fingerprint_follows_the_weights_bytes_and_the_read(lite_checkpoint, tmp_path):
    from dataclasses import replace

    from instr.train.refiner import reads_fingerprint

    p = Predictor.load(lite_checkpoint)
    p.set_refine(True)
    base = reads_fingerprint(p, lite_checkpoint)
    assert reads_fingerprint(p, lite_checkpoint) == base
    p.refine = replace(p.refine, object_planes=not p.refine.object_planes)
    assert reads_fingerprint(p, lite_checkpoint) != base
    p.set_refine(True)
    other = tmp_path / "other.pt"
    other.write_bytes(lite_checkpoint.read_bytes() + b"\0")
    assert reads_fingerprint(p, other) != base
