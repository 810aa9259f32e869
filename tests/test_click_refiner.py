"""annotator.click_refiner: the crop, the features, the identity at start, the file round trip; and the
click protocol the benchmark and the training share."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from annotator import click_refiner
from annotator.click_protocol import farthest_inside, iou, next_click, noc, run_object
from annotator.click_refiner import CHANNELS, SIZE, ClickRefiner


def test_the_crop_holds_the_mask_and_the_clicks_grown_and_never_below_the_minimum_side():
    mask = np.zeros((480, 640), bool)
    mask[200:300, 100:160] = True
    box = click_refiner.crop_box(mask, [(250, 130, True), (210, 400, False)], mask.shape)
    assert box.y0 < 200 and box.y1 > 300 and box.x0 < 100 and box.x1 > 400  # the negative click is inside
    tiny = click_refiner.crop_box(np.zeros((480, 640), bool), [(5, 5, True)], (480, 640))
    assert tiny.y0 == 0 and tiny.x0 == 0 and tiny.y1 >= 5 + 24 and tiny.x1 >= 5 + 24  # clipped at the border


def test_features_put_each_click_where_it_was_made_and_read_the_disparity_relative_to_it():
    h, w = 120, 160
    left = np.full((h, w, 3), 128, np.uint8)
    disparity = np.full((h, w), 20.0, np.float32)
    disparity[:, 80:] = 22.0  # 10% nearer on the right
    mask = np.zeros((h, w), bool)
    mask[40:80, 40:80] = True
    clicks = [(60, 60, True), (60, 120, False)]
    box = click_refiner.crop_box(mask, clicks, (h, w))
    f = click_refiner.features(left, disparity, np.zeros((h, w)), None, mask, clicks, box)
    assert f.shape == (CHANNELS, SIZE, SIZE) and f.dtype == np.float32
    sy, sx = SIZE / (box.y1 - box.y0), SIZE / (box.x1 - box.x0)
    pr, pc = int((60 - box.y0 + 0.5) * sy), int((60 - box.x0 + 0.5) * sx)
    nr, nc = int((60 - box.y0 + 0.5) * sy), int((120 - box.x0 + 0.5) * sx)
    assert f[1, pr, pc] == 1 and f[2, pr, pc] == 0 and f[2, nr, nc] == 1
    assert f[6, pr, pc] == pytest.approx(0.0) and f[6, nr, nc] == pytest.approx(1.0, abs=1e-4)
    assert f[8].max() == 0  # no query: its channel stays empty


def test_an_untrained_refiner_returns_its_proposal():
    torch.manual_seed(0)
    model = ClickRefiner().eval()
    mask = np.zeros((96, 128), bool)
    mask[30:70, 20:90] = True
    clicks = [(50, 50, True)]
    box = click_refiner.crop_box(mask, clicks, mask.shape)
    f = click_refiner.features(np.zeros((96, 128, 3), np.uint8), np.ones((96, 128)), np.zeros((96, 128)), None,
                               mask, clicks, box)
    assert iou(click_refiner.refine(model, f, box, mask), mask) > 0.97


def test_a_refiner_file_round_trips_and_another_file_is_refused(tmp_path):
    model = ClickRefiner((8, 12, 16, 20))
    torch.nn.init.normal_(model.out.weight)
    click_refiner.save_refiner(model, tmp_path / "r.pt", meta={"steps": 1})
    back = click_refiner.load_refiner(tmp_path / "r.pt")
    x = torch.randn(1, CHANNELS, SIZE, SIZE)
    with torch.inference_mode():
        assert torch.allclose(back(x), model.eval()(x))
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a click refiner"):
        click_refiner.load_refiner(tmp_path / "other.pt")


def test_the_protocol_clicks_the_objects_centre_then_its_largest_error():
    gt = np.zeros((60, 80), bool)
    gt[10:50, 10:40] = True
    r, c = farthest_inside(gt)
    assert c in (24, 25) and 24 <= r <= 35  # 15 px from the nearest boundary, the most there is
    pred = gt.copy()
    pred[10:50, 30:40] = False  # a missed strip: a positive click inside it
    r, c, positive = next_click(pred, gt)
    assert positive and gt[r, c] and not pred[r, c]
    pred = gt.copy()
    pred[10:50, 40:70] = True  # a larger spill: a negative click
    r, c, positive = next_click(pred, gt)
    assert not positive and pred[r, c] and not gt[r, c]
    masks = iter([pred, gt])
    ious, _ = run_object(lambda: None, lambda r, c, p: next(masks), gt)
    assert ious[-1] == 1.0 and noc(ious, 0.9) == 2


def test_training_samples_follow_the_protocol_and_a_run_resumes(tmp_path):
    from annotator.click_training import object_samples, train
    from annotator.clicks import ClickSegmenter
    from app.main import DEMO
    from instr.predictor import Predictor
    from instr.stios import StiosDataset

    fr = StiosDataset(DEMO, "rc_visard").load(0)
    p = Predictor.load("lite", fuse=True)
    p.set_stereo_pair(fr.left, fr.right, fr.camera)
    seg = ClickSegmenter(p, refiner=None)
    gt = fr.gt == int(np.unique(fr.gt)[1])
    samples = object_samples(seg, gt)
    assert 1 <= len(samples) <= 5
    feats, target = samples[0]
    assert feats.shape == (CHANNELS, SIZE, SIZE) and target.shape == (SIZE, SIZE)
    assert feats[1].max() == 1 and 0.1 < target.mean() < 0.9  # the first click; the object and its surroundings
    x = np.stack([f for f, _ in samples])
    y = np.stack([t for _, t in samples])
    state = tmp_path / "state.pt"
    train(x, y, steps=2, state_path=state, batch=2)
    assert state.is_file()
    model = train(x, y, steps=3, state_path=state, batch=2)  # resumes at step 2, runs one more
    assert isinstance(model, ClickRefiner) and not model.training


def test_the_app_refuses_a_file_that_is_not_a_click_refiner_in_one_line(tmp_path, capsys):
    from app.main import main

    torch.save({"weights": 1}, tmp_path / "other.pt")
    assert main(["--click-refiner", str(tmp_path / "other.pt"), "--port", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a click refiner" in err[0], err


def test_a_nine_channel_refiner_still_loads_and_widening_it_keeps_its_answers(tmp_path):
    """Refiners saved before the "previous mask" channel read the first 9 features; ``widened``
    gives a 10-channel refiner that answers as the 9-channel one did until training moves it."""
    torch.manual_seed(0)
    old = ClickRefiner(channels=9)
    for p in old.parameters():
        torch.nn.init.normal_(p, std=0.05)
    click_refiner.save_refiner(old, tmp_path / "old.pt")
    loaded = click_refiner.load_refiner(tmp_path / "old.pt")
    assert loaded.channels == 9
    x = torch.randn(2, CHANNELS, SIZE, SIZE)
    wide = click_refiner.widened(loaded)
    assert wide.channels == CHANNELS
    with torch.inference_mode():
        assert torch.allclose(wide(x), old.eval()(x[:, :9]), atol=1e-5)
    mask = np.zeros((200, 200), bool)
    mask[60:140, 60:140] = True
    box = click_refiner.crop_box(mask, [(100, 100, True)], mask.shape)
    feats = x[0].numpy()
    assert np.array_equal(click_refiner.refine(loaded, feats, box, mask), click_refiner.refine(wide, feats, box, mask))


def test_the_previous_channel_holds_the_mask_shown_before_the_click():
    h, w = 120, 160
    mask = np.zeros((h, w), bool)
    mask[40:80, 40:80] = True
    before = np.zeros((h, w), bool)
    before[40:80, 40:60] = True
    box = click_refiner.crop_box(mask, [(60, 70, True)], (h, w))
    args = (np.zeros((h, w, 3), np.uint8), np.ones((h, w), np.float32), np.zeros((h, w)), None, mask,
            [(60, 70, True)], box)
    assert click_refiner.features(*args)[9].max() == 0  # the first click: nothing shown before
    f = click_refiner.features(*args, previous=before)
    assert f[9].max() == 1 and 0.2 < f[9].mean() / f[0].mean() < 0.8
