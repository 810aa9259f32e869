"""Every object's and prediction's fate (instr/eval/fates.py) on a frame built to hold each class once
(`instr eval`'s fates: tests/test_baseline.py)."""

from __future__ import annotations

import numpy as np

from instr.eval.fates import OBJECT_FATES, PREDICTION_FATES, describe_counts, object_fates, total_counts


def scene() -> tuple[np.ndarray, np.ndarray]:
    """gt: A found, B and C merged by one prediction, D split in three, E missed, F found in part;
    predictions also hold a duplicate piece on A and one on the background."""
    gt = np.zeros((60, 120), np.uint8)
    pred = np.zeros_like(gt)
    gt[5:25, 5:25] = 1  # A
    gt[5:25, 30:40], gt[5:25, 42:52] = 2, 3  # B, C side by side
    gt[30:50, 5:45] = 4  # D
    gt[30:50, 60:80] = 5  # E
    gt[5:25, 60:100] = 6  # F
    pred[5:25, 5:25] = 1  # matches A ...
    pred[5:9, 5:9] = 2  # ... but for a corner: a duplicate on A
    pred[5:25, 30:52] = 3  # covers B and C
    pred[30:50, 5:18], pred[30:50, 18:31], pred[30:50, 31:45] = 4, 5, 8  # D in three pieces (IoU < 0.5 each)
    pred[52:58, 100:115] = 6  # on the background
    pred[5:25, 60:72] = 7  # 30% of F
    return pred, gt


def test_each_class_is_named_with_its_counterpart():
    pred, gt = scene()
    res = object_fates(pred, gt, scores=np.linspace(0.9, 0.2, 8))
    objects = {o["id"]: o for o in res["objects"]}
    preds = {p["id"]: p for p in res["predictions"]}
    assert {k: o["fate"] for k, o in objects.items()} == {1: "found", 2: "merged", 3: "merged", 4: "split",
                                                         5: "missed", 6: "partial"}
    assert {k: p["fate"] for k, p in preds.items()} == {1: "matched", 2: "duplicate", 3: "merge", 4: "part",
                                                       5: "part", 6: "false", 7: "part", 8: "part"}
    assert objects[1]["prediction"] == 1 and objects[1]["iou"] > 0.9 and preds[1]["object"] == 1
    assert objects[2]["prediction"] == objects[3]["prediction"] == 3 and sorted(preds[3]["covers"]) == [2, 3]
    assert sorted(objects[4]["parts"]) == [4, 5, 8] and objects[5]["prediction"] is None
    assert preds[6]["object"] is None and preds[1]["score"] == np.float32(0.9)
    counts = res["counts"]
    assert sum(counts["objects"].values()) == 6 and sum(counts["predictions"].values()) == 8
    assert set(counts["objects"]) == set(OBJECT_FATES) and set(counts["predictions"]) == set(PREDICTION_FATES)


def test_totals_sum_frames_and_read_as_one_line():
    pred, gt = scene()
    one = object_fates(pred, gt)
    total = total_counts([{"fates": one}, {"fates": one}, {"no": "fates"}])
    assert total["objects"]["merged"] == 4 and total["predictions"]["part"] == 8
    line = describe_counts(total)
    assert line.startswith("objects: found 2, merged 4, split 2, partial 2, missed 2; predictions: merge 2")


def test_nothing_predicted_or_nothing_there():
    gt = np.zeros((20, 20), np.uint8)
    gt[2:8, 2:8] = 1
    res = object_fates(np.zeros_like(gt), gt)
    assert res["counts"]["objects"]["missed"] == 1 and res["predictions"] == []
    res = object_fates(gt.copy(), np.zeros_like(gt))
    assert res["objects"] == [] and res["counts"]["predictions"]["false"] == 1



def test_the_eval_tab_names_each_frames_errors():
    from app.eval_panel import frame_label

    pred, gt = scene()
    row = {"frame": "oakd/desk/00", "iou": 0.412, "fates": object_fates(pred, gt)}
    assert frame_label(row) == "oakd/desk/00  IoU 41.2 · merged 2, split 1, partial 1, missed 1, false 1"
    assert frame_label({"frame": "oakd/stairs/00", "iou": float("nan")}) == "oakd/stairs/00  no object"


def test_the_eval_list_sorts_filters_and_exports():
    from app.eval_panel import ANY, rows_csv, sorted_rows, surface_lines

    pred, gt = scene()
    bad = object_fates(pred, gt)
    good = object_fates(gt.copy(), gt)
    rows = [{"frame": "s/a/00", "surface": "a", "iou": 0.3, "f1": 0.5, "fates": bad, "disp_epe": 1.0},
            {"frame": "s/a/01", "surface": "a", "iou": 0.9, "f1": 0.95, "fates": good, "disp_epe": 4.0},
            {"frame": "s/b/00", "surface": "b", "iou": 0.6, "f1": 0.7, "fates": good},
            {"frame": "s/b/01", "surface": "b", "iou": float("nan"), "f1": float("nan"), "fates": good}]
    assert [r["frame"] for r in sorted_rows(rows, "mIoU")] == ["s/a/00", "s/b/00", "s/a/01", "s/b/01"]
    assert [r["frame"] for r in sorted_rows(rows, "disparity EPE")][:2] == ["s/a/01", "s/a/00"]
    assert [r["frame"] for r in sorted_rows(rows, "missed", error="missed")] == ["s/a/00"]
    assert [r["frame"] for r in sorted_rows(rows, "F1", surface="b")] == ["s/b/00", "s/b/01"]
    assert sorted_rows(rows, "mIoU", ANY, "split")[0]["frame"] == "s/a/00"
    lines = rows_csv(sorted_rows(rows, "mIoU")).decode().splitlines()
    assert lines[0].startswith("frame,surface,miou,f1") and lines[1].startswith("s/a/00,a,30.0000,50.0000")
    assert len(lines) == 5 and surface_lines(rows)[0] == "a: mIoU 60.0 · F1 72.5 (2 frames)"
