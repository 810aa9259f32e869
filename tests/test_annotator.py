"""Annotator data layer: mask operations, undo/redo, z-order, fill tools, formats, sessions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from annotator import tools
from annotator.document import AnnotationError, Document
from annotator.formats import from_coco, load_state, read_labels, read_stios, save_state, to_coco, write_stios
from annotator.session import FrameLockedError, FrameSession
from instr.stios import StiosDataset, write_frame


def rect(shape, y0, y1, x0, x1):
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


def test_paint_erase_undo_redo_bounded_diffs():
    doc = Document((400, 600))
    a = doc.add_instance("a")
    for k in range(60):
        doc.paint(a.id, rect(doc.shape, k, k + 5, 10, 20))
    assert len(doc.undo_stack) == 61 and doc.get(a.id).mask.sum() == 64 * 10
    # diffs store only the changed box: far less than 60 full masks
    assert doc.history_bytes() < 60 * 400 * 600 / 20
    doc.paint(a.id, rect(doc.shape, 0, 100, 0, 600), erase=True)
    assert doc.get(a.id).mask.sum() == 0
    doc.undo()
    assert doc.get(a.id).mask.sum() == 640
    for _ in range(55):
        doc.undo()
    assert doc.get(a.id).mask.sum() == 5 * 10 * 1 + 4 * 10  # after 5 paints: rows 0..8
    for _ in range(55):
        doc.redo()
    assert doc.get(a.id).mask.sum() == 640
    assert doc.redo() is not None and doc.get(a.id).mask.sum() == 0
    assert doc.redo() is None


def test_zorder_flatten_select_delete_rename_are_undoable():
    doc = Document((10, 10))
    doc.add_instance("a", 3)
    doc.add_instance("b", 7)
    doc.paint(3, rect(doc.shape, 0, 6, 0, 6))
    doc.paint(7, rect(doc.shape, 4, 10, 4, 10))
    assert doc.flatten()[5, 5] == 7 and doc.instance_at(5, 5) == 7
    doc.move(3, +1)  # bring a forward: it now owns the overlap
    assert doc.flatten()[5, 5] == 3
    doc.undo()
    assert doc.flatten()[5, 5] == 7
    doc.rename(7, "mug")
    doc.delete_instance(7)
    assert doc.flatten()[8, 8] == 0
    doc.undo()
    doc.undo()
    assert doc.get(7).label == "b" and doc.flatten()[8, 8] == 7
    with pytest.raises(AnnotationError):
        doc.add_instance("dup", 3)
    with pytest.raises(AnnotationError):
        doc.add_instance("big", 256)


def test_stroke_has_no_gaps_and_polygon_fills():
    shape = (100, 200)
    s = tools.stroke_region(shape, [(10, 50), (190, 50)], 3)  # two far-apart drag points
    assert s[50, 10:191].all()
    p = tools.polygon_region(shape, [(10, 10), (60, 10), (60, 40), (10, 40)])
    assert p[20, 30] and not p[50, 30] and abs(int(p.sum()) - 51 * 31) < 120


def test_grabcut_superpixels_and_stereo_fill():
    img = np.full((120, 160, 3), 40, np.uint8)
    img[30:90, 50:110] = (220, 60, 60)
    rng = np.random.default_rng(0)
    img = np.clip(img + rng.normal(0, 5, img.shape), 0, 255).astype(np.uint8)
    gc = tools.grabcut_region(img, (40, 20, 120, 100))
    truth = rect((120, 160), 30, 90, 50, 110)
    assert (gc & truth).sum() / (gc | truth).sum() > 0.9
    sp = tools.superpixels(img, 200)
    snapped = tools.snap_to_superpixels(rect((120, 160), 32, 88, 52, 108), sp)
    assert (snapped & truth).sum() / (snapped | truth).sum() > 0.8
    disp = np.full((120, 160), 10.0, np.float32)
    disp[30:90, 50:110] = 25 + np.linspace(0, 2, 60)[None]  # a smooth object surface on a far table
    fill = tools.stereo_fill(disp, (80, 60))
    assert np.array_equal(fill, truth)


def test_formats_round_trip(tmp_path):
    doc = Document((30, 40))
    doc.add_instance("003_cracker_box", 1, rect(doc.shape, 0, 10, 0, 10))
    doc.add_instance("custom thing", 200, rect(doc.shape, 5, 20, 5, 30))
    write_stios(tmp_path / "gt.png", doc)
    back = read_stios(tmp_path / "gt.png")
    assert np.array_equal(back.flatten(), doc.flatten()) and [i.id for i in back.instances] == [1, 200]
    coco = json.loads(json.dumps(to_coco(doc, "left_rgb/00.png")))
    again = from_coco(coco)
    assert np.array_equal(again.flatten(), doc.flatten())
    save_state(tmp_path / "s.npz", doc)
    st = load_state(tmp_path / "s.npz")
    assert [i.label for i in st.instances] == ["003_cracker_box", "custom thing"]
    assert all(np.array_equal(x.mask, y.mask) for x, y in zip(st.instances, doc.instances))  # overlaps kept


def test_session_saves_every_commit_resumes_and_locks(tmp_path):
    img = np.zeros((30, 40, 3), np.uint8)
    write_frame(tmp_path, "rc_visard", "desk", "00", img, img)
    write_frame(tmp_path, "rc_visard", "desk", "01", img, img)
    surface = tmp_path / "rc_visard" / "desk"
    s = FrameSession(surface, "00", (30, 40), who="tab-a", scheme="custom")
    inst = s.doc.add_instance("bowl", 4)
    s.commit(s.doc.paint(inst.id, rect((30, 40), 2, 8, 2, 8)))
    with pytest.raises(FrameLockedError, match="tab-a"):  # a second tab, even in the same process
        FrameSession(surface, "00", (30, 40), who="tab-b")
    assert (surface / "gt" / "00.png").stat().st_mode & 0o777 == 0o644  # the usual mode, not mkstemp's 0600
    # labels are per frame: instance 4 of frame 01 has its own name
    other = FrameSession(surface, "01", (30, 40), who="tab-b", scheme="custom")
    other.commit(other.doc.paint(other.doc.add_instance("mug", 4).id, rect((30, 40), 0, 5, 0, 5)))
    other.close()
    assert read_labels(surface / "labels" / "00.json") == {4: "bowl"}
    assert read_labels(surface / "labels" / "01.json") == {4: "mug"}
    s.close()
    resumed = FrameSession(surface, "00", (30, 40), who="tab-c")
    assert resumed.doc.get(4).mask.sum() == 36 and resumed.doc.get(4).label == "bowl"
    ds = StiosDataset(tmp_path)
    fr = ds.load(0)
    assert fr.gt is not None and (fr.gt == 4).sum() == 36  # the project's reader sees the labels
    resumed.close()
    with pytest.raises(FrameLockedError):  # a closed session must not write any more
        resumed.commit()


def test_lock_of_a_killed_process_never_blocks(tmp_path):
    """kill -9 leaves no lock behind: the kernel drops a dead process's flock at once."""
    import subprocess
    import sys
    import time

    img = np.zeros((30, 40, 3), np.uint8)
    write_frame(tmp_path, "rc_visard", "desk", "00", img, img)
    surface = tmp_path / "rc_visard" / "desk"
    code = ("import sys, time; from annotator.session import FrameSession; "
            f"s = FrameSession({str(surface)!r}, '00', (30, 40), who='killed'); print('locked', flush=True); "
            "time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(FrameLockedError, match="killed"):
            FrameSession(surface, "00", (30, 40))
        proc.kill()
        proc.wait(10)
        t0 = time.time()
        FrameSession(surface, "00", (30, 40)).close()  # no waiting for anything to go stale
        assert time.time() - t0 < 1.0
    finally:
        proc.kill()
