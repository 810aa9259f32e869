"""STIOS layout reader, renderer determinism, and the evaluation metrics on hand-computed cases."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from instr.camera import Camera
from instr.eval.metrics import disparity_errors, stios_scores, xie_scores
from instr.stios import StiosDataset, StiosError, write_camera, write_frame
from instr.synth.generate import render_frame


def test_reader_real_stios_conventions(tmp_path):
    img = np.zeros((96, 128, 3), np.uint8)
    gt_big = np.zeros((192, 256), np.uint8)
    gt_big[:96, :128] = 5  # YCB id 5 stored at twice the colour resolution
    write_frame(tmp_path, "zed", "white_table", "00", img, img, gt_big, np.full((96, 128), 800.0, np.float32))
    depth = np.load(tmp_path / "zed/white_table/depth/00.npy")
    depth[0, 0] = np.nan
    np.save(tmp_path / "zed/white_table/depth/00.npy", depth)
    write_frame(tmp_path, "zed", "white_table", "01", img, img)  # no gt: prediction only
    (tmp_path / "zed" / "notes").mkdir()  # an extra folder without left_rgb is ignored
    (tmp_path / "zed" / "README.txt").write_text("x")
    ds = StiosDataset(tmp_path)
    assert [f.key for f in ds.frames] == ["zed/white_table/00", "zed/white_table/01"]
    fr = ds.load(0)
    assert fr.gt.shape == (96, 128) and set(np.unique(fr.gt)) == {0, 5} and (fr.gt == 5).sum() == 48 * 64
    assert fr.depth[1, 1] == pytest.approx(0.8) and fr.depth[0, 0] == 0  # mm -> m, NaN -> invalid
    assert fr.camera.width == 128 and fr.camera.fx == pytest.approx(1390.0277 * 128 / 2208, rel=1e-5)
    assert ds.load(1).gt is None


def test_reader_errors(tmp_path):
    with pytest.raises(StiosError, match="not found"):
        StiosDataset(tmp_path / "nope")
    img = np.zeros((10, 12, 3), np.uint8)
    write_frame(tmp_path, "cam", "s", "00", img, np.zeros((10, 10, 3), np.uint8))
    write_camera(tmp_path, "cam", Camera(10, 10, 6, 5, 0.1, 12, 10))
    ds = StiosDataset(tmp_path)
    with pytest.raises(StiosError, match="differ in size"):
        ds.load(0)
    (tmp_path / "cam/s/right_rgb/00.png").unlink()
    with pytest.raises(StiosError, match="right image"):
        StiosDataset(tmp_path)


def test_renderer_is_deterministic_and_exact():
    cam = Camera.preset("zed", 160, 120)
    a, b = render_frame(3, cam), render_frame(3, cam)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.gt, b.gt) and np.array_equal(a.depth, b.depth)
    c = render_frame(4, cam)
    assert not np.array_equal(a.left, c.left)
    assert a.gt.max() >= 1 and (a.depth > 0).mean() > 0.9


def test_renderer_pair_is_geometrically_consistent():
    """Warping the right view by the gt disparity reproduces the left view on visible object pixels."""
    cam = Camera.preset("rc_visard", 320, 240)
    fr = render_frame(11, cam)
    disp = cam.depth_to_disparity(fr.depth)
    xs = np.arange(320)[None].repeat(240, 0).astype(np.float32) - disp
    ys = np.arange(240)[:, None].repeat(320, 1).astype(np.float32)
    warped = cv2.remap(fr.right, xs, ys, cv2.INTER_LINEAR)
    m = (fr.gt > 0) & (xs > 2)
    m = cv2.erode(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    err = np.abs(warped.astype(int) - fr.left.astype(int))[m].mean()
    assert err < 12  # noise sigma up to 4 grey levels, plus occlusions


def masks(*rects, shape=(10, 10)):
    out = []
    for y0, y1, x0, x1 in rects:
        m = np.zeros(shape, bool)
        m[y0:y1, x0:x1] = True
        out.append(m)
    return np.stack(out)


def test_stios_protocol_hand_cases():
    gt = np.zeros((10, 10), np.uint8)
    gt[0:5, 0:5] = 3
    gt[5:10, 5:10] = 9
    perfect = np.concatenate([masks((5, 10, 5, 10), (0, 5, 0, 5)), np.zeros((13, 10, 10), bool)])  # swapped order
    s = stios_scores(perfect, gt)
    assert s["iou"] == pytest.approx(1.0) and s["f1"] == pytest.approx(1.0)
    empty = np.zeros((15, 10, 10), bool)
    assert stios_scores(empty, gt)["iou"] == pytest.approx(0.0)
    # over-segmented: object 3 split into two halves -> one half TP, the other FP; TP 10+25, FP 15? -> hand count
    over = np.concatenate([masks((0, 5, 0, 2), (0, 5, 2, 5), (5, 10, 5, 10)), np.zeros((12, 10, 10), bool)])
    s = stios_scores(over, gt)
    tp, fp, fn = 15 + 25, 10, 10  # matched: the 3-wide half (15 px) and object 9; the 2-wide half is FP
    assert s["iou"] == pytest.approx(tp / (tp + fp + fn))
    assert s["precision"] == pytest.approx(tp / (tp + fp)) and s["recall"] == pytest.approx(tp / (tp + fn))


def test_xie_metrics_and_disparity_error():
    gt = np.zeros((20, 20), np.uint8)
    gt[2:10, 2:10] = 1
    gt[12:18, 12:18] = 2
    assert xie_scores(gt.copy(), gt)["overlap_f"] == pytest.approx(1.0)
    assert xie_scores(gt.copy(), gt)["boundary_f"] == pytest.approx(1.0)
    pred = np.zeros_like(gt)
    pred[2:10, 2:6] = 1  # half of object 1, object 2 missed
    x = xie_scores(pred, gt)
    assert x["overlap_p"] == pytest.approx(1.0) and x["overlap_r"] == pytest.approx(32 / (64 + 36))
    assert x["obj_f75"] == 0.0
    d = disparity_errors(np.full((4, 4), 10.0), np.full((4, 4), 12.0), np.ones((4, 4), bool))
    assert d["epe"] == pytest.approx(2.0) and d["bad3"] == 0.0


def test_second_held_out_domain_is_disjoint_from_training_and_validation():
    """split domain2 draws families and photos no other split draws, with a lower, tilted camera."""
    import numpy as np
    import pytest

    from instr.synth import shapes
    from instr.synth.scene import make_scene

    seen: dict[str, set[str]] = {"train": set(), "val": set(), "domain2": set()}
    elevations: dict[str, list[float]] = {k: [] for k in seen}
    for split in seen:
        for seed in range(40):
            scene = make_scene(np.random.default_rng(seed), "simple", split)
            seen[split] |= {o.family for o in scene.objects}
            elevations[split].append(scene.meta["elevation_deg"])
    assert not seen["train"] & set(shapes.DOMAIN2_SHAPES) and not seen["val"] & set(shapes.DOMAIN2_SHAPES)
    assert set(shapes.DOMAIN2_SHAPES) <= seen["domain2"]
    assert max(elevations["domain2"]) <= 40 < min(elevations["train"]) + 10
    with pytest.raises(ValueError, match="unknown split"):
        make_scene(np.random.default_rng(0), "simple", "test")


def test_broader_training_split_adds_families_no_other_split_draws(monkeypatch):
    """split train2 draws the TRAIN2 shapes and textures; train, val and domain2 never do."""
    import numpy as np

    from instr.synth import scene as scene_mod
    from instr.synth import shapes, textures

    drawn: list[str] = []
    make_texture = textures.make_texture
    monkeypatch.setattr(textures, "make_texture", lambda rng, family: drawn.append(family) or make_texture(rng, family))
    seen: dict[str, tuple[set[str], set[str]]] = {}
    for split in ("train", "val", "domain2", "train2"):
        families: set[str] = set()
        drawn.clear()
        for seed in range(30):
            families |= {o.family for o in scene_mod.make_scene(np.random.default_rng(seed), "simple", split).objects}
        seen[split] = (families, set(drawn))
    for split in ("train", "val", "domain2"):
        assert not seen[split][0] & set(shapes.TRAIN2_SHAPES), split
        assert not seen[split][1] & set(textures.TRAIN2_TEXTURES), split
    assert set(shapes.TRAIN2_SHAPES) <= seen["train2"][0] and set(textures.TRAIN2_TEXTURES) <= seen["train2"][1]
    assert seen["train"][0] <= seen["train2"][0] | set(shapes.TRAIN2_SHAPES)
    assert not seen["train2"][0] & (set(shapes.HELD_OUT_SHAPES) | set(shapes.DOMAIN2_SHAPES))
    assert not seen["train2"][1] & (set(textures.HELD_OUT_TEXTURES) | set(textures.DOMAIN2_TEXTURES))


def test_new_shape_families_are_closed_meshes_resting_on_the_table():
    import numpy as np

    from instr.synth import shapes

    rng = np.random.default_rng(5)
    for make in (shapes.superquadric, shapes.extrusion, lambda r: shapes.deform(shapes.box(r), r)):
        for _ in range(5):
            v, t = make(rng)
            assert np.isfinite(v).all() and abs(float(v[:, 2].min())) < 1e-6 and 0.005 < float(v[:, 2].max()) < 0.3
            assert t.min() >= 0 and t.max() < len(v)
            # closed: every edge is shared by exactly two triangles
            edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
            _, counts = np.unique(edges, axis=0, return_counts=True)
            assert (counts == 2).all()


def test_scene_conditions_apart_from_the_objects():
    """The second domain's scene conditions can be set apart from its shapes and textures: under
    "lights" or "camera" a validation scene keeps its very objects; "train3" draws domain 2's
    conditions on about half its scenes and never its shapes or textures."""
    from instr.synth import shapes
    from instr.synth.scene import CONDITIONS, make_scene

    def scene(seed, split, conditions=None):
        return make_scene(np.random.default_rng(seed), "simple", split, conditions=conditions)

    for seed in range(5):
        plain = scene(seed, "val")
        assert plain.meta == scene(seed, "val", ()).meta  # no condition: validation's own scene
        for condition in ("lights", "camera"):
            moved = scene(seed, "val", (condition,))
            assert [o.family for o in moved.objects] == [o.family for o in plain.objects]
            assert all(np.array_equal(a.translation, b.translation) for a, b in zip(moved.objects, plain.objects))
        assert scene(seed, "val", ("camera",)).meta["elevation_deg"] <= 40
        assert "ambient" in scene(seed, "val", ("lights",)).meta and "ambient" not in plain.meta
        assert scene(seed, "domain2").meta == scene(seed, "domain2", CONDITIONS).meta
    low = [scene(seed, "train3").meta["elevation_deg"] <= 40 for seed in range(60)]
    assert 0.3 < np.mean(low) < 0.9  # camera on half the scenes; a 30-89 draw is <= 40 a sixth of the time
    families = {o.family for seed in range(40) for o in scene(seed, "train3").objects}
    assert not families & (set(shapes.DOMAIN2_SHAPES) | set(shapes.HELD_OUT_SHAPES))
    with pytest.raises(ValueError, match="unknown scene condition"):
        scene(0, "val", ("fog",))
