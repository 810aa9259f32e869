"""Pushing a tab's state into its viser scene. Scene tree:

    /images/left          left image with instance overlay (or each gt object's fate)
    /images/right         right image (or the gt objects with their ids and fates)
    /images/attention     the selected query's attention over the left image
    /images/disparity     predicted disparity (or depth), colour-mapped
    /images/reference     gt depth or SGBM disparity, when available
    /images/gallery       every query's attention, framed where it found an object
    /images/titles/*      panel titles
    /images/colorbars/*   colour bars with units under the map panels
    /cloud/points         back-projected predicted disparity
    /cloud/reference      SGBM or gt cloud
    /cloud/camera         the left camera frustum

Every 2-D panel is an ``ImagePlane``: the one screen <-> image mapping (``app.image_plane``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import viser

from instr.palette import REFERENCE_COLOR, colorize, instance_colors
from instr.read.layer_ensemble import ENSEMBLE

from . import compare_view, compose, fate_view, image_plane, selection
from .image_plane import ImagePlane, aim_camera, fit_camera
from .state import ClientState

PANEL_W = 1.0  # world width of one image panel in the 2-D view
GAP = 0.06  # between columns
TITLE_H = 0.08  # title band above each panel
BAR_H = 0.075  # colour-bar band below the map panels
JPEG_Q = 85
CLOUD_POINTS = 80_000  # about this many points in the 3-D view
FOV_2D, FOV_3D = 30.0, 60.0  # degrees; a narrow field keeps the 2-D grid nearly orthographic
# camera frame (x right, y down, z forward) -> viewer world (x right, y up, z towards the viewer)
CAM_TO_WORLD_WXYZ = (0.0, 1.0, 0.0, 0.0)

GRID = (("left", "right", "attention"), ("disparity", "reference", "gallery"))
MEAN_OF_LAYERS = "mean of all"  # the "Decoder layer" choice that reads the layer ensemble


def layer_label(layer: int | str) -> str:
    """A decoder layer or ``ENSEMBLE`` as the "Decoder layer" dropdown names it."""
    return MEAN_OF_LAYERS if layer == ENSEMBLE else str(layer)


def layer_value(label: str) -> int | str:
    """The dropdown's label back to a layer index or ``ENSEMBLE``."""
    return ENSEMBLE if label == MEAN_OF_LAYERS else int(label)


@dataclass
class DisplaySettings:
    opacity: float = 0.5
    score_threshold: float = 0.5
    layer: int | str | None = None  # decoder layer of masks and attention, or ENSEMBLE; None: the weights' choice
    head: int | None = None
    query: int = 0
    show_errors: bool = False
    map_kind: str = "disparity"  # or "depth"
    map_min: float = 0.0
    map_max: float = 0.0  # 0 = automatic
    mode: str = "2D"
    point_size: float = 0.003
    cloud_colors: str = "rgb"
    reference_cloud: str = "none"  # "sgbm", "gt" or "none"
    max_depth: float = 3.0
    max_disagreement: float = 0.0  # px; > 0 hides the points whose two views disagree more (0: all points)
    large_gallery: bool = False  # the query gallery alone over the whole 2-D view
    compare: str = "none"  # another read in place of the right view (``compare_view.compare_choices``)


def panel_layout(shape: tuple[int, int]) -> dict[str, ImagePlane]:
    """The 3 x 2 grid of 2-D panels for an (h, w) frame: left, right, attention on top; disparity,
    reference and the query gallery below. Row 0 of every panel is at its top."""
    aspect = shape[0] / shape[1]
    row_h = TITLE_H + aspect * PANEL_W + BAR_H
    out = {}
    for r, names in enumerate(GRID):
        cy = -r * row_h - TITLE_H - aspect * PANEL_W / 2
        for c, name in enumerate(names):
            out[name] = ImagePlane(((c - 1) * (PANEL_W + GAP), cy), PANEL_W, shape)
    return out


def layout_bounds(shape: tuple[int, int]) -> tuple[float, float, float, float]:
    """(left, right, bottom, top) of the whole grid, titles and colour bars included."""
    planes = panel_layout(shape)
    left = min(p.bounds[0] for p in planes.values())
    right = max(p.bounds[1] for p in planes.values())
    bottom = min(p.bounds[2] for p in planes.values()) - BAR_H
    return left, right, bottom, 0.0


def head_label(head: int | None) -> str:
    """The Attention tab's head as titles name it ('head mean': averaged over the heads)."""
    return "head mean" if head is None else f"head {head}"


def layer_text(s: DisplaySettings, mask_layer: int | None) -> str:
    """Which decoder layer's attention is shown: 'layer 1', or 'layer 2 of mean' for the ensemble (short:
    a title stays within its 640-px-wide panel at 1200x800)."""
    if s.layer is None:
        return "mask layer"
    if s.layer == ENSEMBLE:
        return ("the reference" if mask_layer is None else f"layer {mask_layer}") + " of mean"
    return f"layer {s.layer}"


def large_gallery_plane(shape: tuple[int, int], gallery_shape: tuple[int, int]) -> ImagePlane:
    """The large gallery's plane: the grid's whole width below one title band, or less where the
    gallery is taller than the grid."""
    left, right, bottom, top = layout_bounds(shape)
    width = right - left
    height = top - TITLE_H - bottom
    aspect = gallery_shape[0] / gallery_shape[1]
    width = min(width, height / aspect)
    return ImagePlane(((left + right) / 2, top - TITLE_H - width * aspect / 2), width, gallery_shape)


def panel_titles(s: DisplaySettings, ref_label: str | None, mask_layer: int | None = None,
                 has_gt: bool = True) -> dict[str, str]:
    """mask_layer: the layer the ensemble is matched to, whose attention it shows; has_gt: whether the
    frame has gt objects to show fates against."""
    unit = "m" if s.map_kind == "depth" else "px"
    kind = "disparity" if s.map_kind == ERROR_MAP else s.map_kind
    fates = s.show_errors and has_gt
    left = "left: each object's fate" if fates else "left + instance masks"
    right = "gt objects: id and fate" if fates else "right"
    if s.compare != "none":
        right = f"{s.compare}: red where it differs"
    return {"left": left, "right": right,
            "attention": f"attention: query {s.query}, {layer_text(s, mask_layer)}, {head_label(s.head)}",
            "disparity": (f"INSTR disparity error vs {ref_label} (px)" if s.map_kind == ERROR_MAP and ref_label
                          else f"INSTR {s.map_kind} ({unit})"), "reference": f"{ref_label} {kind} ({unit})"
            if ref_label else "reference: none for this frame",
            "gallery": f"all queries, {head_label(s.head)} (framed: found an object)"}


def _map_range(values: np.ndarray, s: DisplaySettings) -> tuple[float, float]:
    if s.map_max > s.map_min:
        return s.map_min, s.map_max
    sub = values[::4, ::4]  # percentiles of a subsample: same range, 16x less sorting
    valid = sub[sub > 0]
    if not valid.size:
        return 0.0, 1.0
    return float(np.percentile(valid, 2)), float(np.percentile(valid, 98))


ERROR_MAP = "disparity error"  # the Map choice that shows |INSTR - reference| in px


def disparity_error(disparity: np.ndarray, ref: np.ndarray | None) -> np.ndarray:
    """(H, W) |disparity - ref| in px where the reference has a disparity (> 0), NaN elsewhere."""
    if ref is None:
        return np.full(disparity.shape, np.nan, np.float32)
    return np.where(ref > 0, np.abs(disparity - ref), np.nan).astype(np.float32)


def _error_scale(err: np.ndarray) -> float:
    """The error map's top: its 98th percentile, at least 3 px (the bad-3 threshold stays visible)."""
    valid = err[np.isfinite(err)]
    return max(3.0, float(np.percentile(valid, 98))) if valid.size else 3.0


def reference_map(state: ClientState, s: DisplaySettings) -> tuple[np.ndarray | None, str | None]:
    """gt depth/disparity when the frame has it, else SGBM disparity, in the chosen kind; and its name."""
    fr = state.frame
    if fr is None:
        return None, None
    if fr.depth is not None:  # the error map compares disparities
        return (fr.depth if s.map_kind == "depth" else fr.gt_disparity()), "gt"
    if state.sgbm is not None:
        return (fr.camera.disparity_to_depth(state.sgbm) if s.map_kind == "depth" else state.sgbm), "SGBM"
    return None, None


def _title(client: viser.ClientHandle, name: str, plane: ImagePlane, text: str) -> None:
    left, _, _, top = plane.bounds
    client.scene.add_label(f"/images/titles/{name}", text, position=(left, top + 0.012, 0.0), anchor="bottom-left",
                           font_size_mode="scene", font_scene_height=0.045)


def _strip(client: viser.ClientHandle, name: str, image: np.ndarray, left: float, top: float, width: float) -> None:
    """A legend or colour bar image, ``width`` world units wide, its top-left corner at (left, top)."""
    height = width * image.shape[0] / image.shape[1]
    ImagePlane((left + width / 2, top - height / 2), width, image.shape[:2]).show(client.scene, name, image,
                                                                                jpeg_quality=None, resend=False)


def _hide(client: viser.ClientHandle, name: str) -> None:
    """An empty, hidden node in place of what ``name`` showed."""
    client.scene.add_frame(name, show_axes=False, visible=False)
    image_plane.forget(client.scene, name)


def show_images(client: viser.ClientHandle, state: ClientState, s: DisplaySettings) -> dict[str, np.ndarray]:
    """Draw every 2-D panel; returns what each panel shows (as the browser receives it)."""
    fr, b = state.frame, state.bundle
    if fr is None:
        return {}
    planes = panel_layout(fr.left.shape[:2])
    shown: dict[str, np.ndarray] = {"right": fr.right}
    left = fr.left
    ref, ref_label = reference_map(state, s)  # titled while predicting too: the frame has it or not
    if b is not None:
        inst = b.instances(s.score_threshold, s.layer)
        if s.show_errors and fr.gt is not None:  # what became of each object, and the gt beside it
            fates = b.fates(fr.gt, s.score_threshold, s.layer)
            left = fate_view.fate_overlay(fr.left, inst.instances, fr.gt, fates)
            shown["right"] = fate_view.gt_panel(fr.left, fr.gt, fates)
        else:
            left = compose.instance_overlay(fr.left, inst, s.opacity, state.hidden)
        bars = {}
        if s.map_kind == ERROR_MAP:  # |INSTR - reference| where the reference has a disparity; the reference beside it
            err = disparity_error(b.disparity, ref)
            lo, hi = _map_range(err, s) if s.map_max > s.map_min else (0.0, _error_scale(err))
            shown["disparity"] = colorize(err, lo, hi)
            bars["disparity"] = compose.colorbar(lo, hi, "px")
            if ref is not None:
                rlo, rhi = _map_range(ref, DisplaySettings())
                shown["reference"] = compose.depth_image(ref, rlo, rhi)
                bars["reference"] = compose.colorbar(rlo, rhi, "px")
        else:
            values = b.depth if s.map_kind == "depth" else b.disparity
            lo, hi = _map_range(values, s)
            shown["disparity"] = compose.depth_image(values, lo, hi)
            if ref is not None:
                shown["reference"] = compose.depth_image(ref, lo, hi)
            bars["disparity"] = bars["reference"] = compose.colorbar(lo, hi, "m" if s.map_kind == "depth" else "px")
        maps = b.attention_maps(s.layer, s.head)
        shown["attention"] = compose.attention_overlay(fr.left, maps[min(s.query, len(maps) - 1)],
                                                       coverage=b.attention_coverage)
        shown["gallery"] = b.gallery(s.layer, s.head, frozenset(int(x) for x in inst.query_ids))
    for name in ("disparity", "reference"):  # a colour bar under each map shown (none while predicting)
        pl = planes[name]
        if name in shown:
            _strip(client, f"/images/colorbars/{name}", bars[name], pl.bounds[0], pl.bounds[2] - 0.012, pl.width)
        else:
            _hide(client, f"/images/colorbars/{name}")
    shown["left"] = left
    if b is not None and s.compare != "none":  # another read beside the one shown, the difference marked
        other = compare_view.other_read(s.compare, b, state.single_pass, s.score_threshold)
        if other is not None:
            diff = compare_view.difference(inst.instances, other.instances).diff
            shown["right"] = compare_view.compare_panel(fr.left, other, diff, s.opacity)
    if b is not None and state.selected is not None:  # the selected object and its counterpart, outlined
        sel = selection.current(b, fr.gt, state.selected, s.score_threshold, s.layer)
        aligned = ("right",) if shown["right"] is not fr.right else ()  # the gt objects or another read
        selection.outlined(sel, shown, inst.instances, fr.gt, ("left", "attention", "disparity", *aligned))
    titles = panel_titles(s, ref_label, None if b is None else b.mask_layer, fr.gt is not None and b is not None)
    if s.compare != "none" and shown["right"] is fr.right:  # not there yet (the single pass being predicted)
        titles["right"] = "right"
    if s.large_gallery and b is not None:  # every query's map at a readable size, the panels hidden
        g = b.gallery(s.layer, s.head, frozenset(int(x) for x in inst.query_ids), large=True)
        plane = large_gallery_plane(fr.left.shape[:2], g.shape[:2])
        plane.show(client.scene, "/images/large_gallery", g, jpeg_quality=JPEG_Q, resend=False)
        _title(client, "large_gallery", plane, f"all queries' attention ({layer_text(s, b.mask_layer)}, "
               f"{head_label(s.head)}; framed: found an object)")
        for name in planes:
            _hide(client, f"/images/{name}")
            _hide(client, f"/images/titles/{name}")
        for name in ("disparity", "reference"):
            _hide(client, f"/images/colorbars/{name}")
        return {"large_gallery": g}
    _hide(client, "/images/large_gallery")
    _hide(client, "/images/titles/large_gallery")
    for name, plane in planes.items():
        if name in shown:  # a panel whose pixels did not change (the right view, the gt) is not sent again
            plane.show(client.scene, f"/images/{name}", shown[name], jpeg_quality=JPEG_Q, resend=False)
        else:
            _hide(client, f"/images/{name}")
    for name, text in titles.items():
        _title(client, name, planes[name], text)
    return shown


def show_cloud(client: viser.ClientHandle, state: ClientState, s: DisplaySettings) -> None:
    fr, b = state.frame, state.bundle
    if fr is None or b is None:
        return
    cam = b.camera
    depth = np.where(b.depth <= s.max_depth, b.depth, 0)
    # every 2nd pixel at 640x480 (77k points, each 3 mm wide at 0.8 m: the same look): a software-GL
    # browser draws the whole frame's 307k points in about 7 s, a quarter of them in about one
    stride = max(1, round(np.sqrt(fr.left.shape[0] * fr.left.shape[1] / CLOUD_POINTS)))
    mask = np.zeros(depth.shape, bool)
    mask[::stride, ::stride] = True
    agreeing = b.agreeing(s.max_disagreement)
    if agreeing is not None:
        mask &= agreeing
    pts, pix = cam.backproject(depth, mask)
    if s.cloud_colors == "instances":
        inst = b.instances(s.score_threshold, s.layer)
        # id k -> query + 1, so a query keeps its colour across frames; 0 stays background (also
        # when no instance passed the threshold)
        to_query = np.concatenate([[0], inst.query_ids.astype(np.int64) + 1])
        colors = instance_colors(to_query[inst.instances.astype(np.int64)])
        cols = np.where((inst.instances[pix[:, 0], pix[:, 1]] > 0)[:, None], colors[pix[:, 0], pix[:, 1]],
                        fr.left[pix[:, 0], pix[:, 1]] // 3)
    else:
        cols = fr.left[pix[:, 0], pix[:, 1]]
    client.scene.add_point_cloud("/cloud/points", pts.astype(np.float32), cols.astype(np.uint8),
                                 point_size=s.point_size, precision="float32", wxyz=CAM_TO_WORLD_WXYZ)
    ref = None
    if s.reference_cloud == "gt" and fr.depth is not None:
        ref = fr.depth
    elif s.reference_cloud == "sgbm" and state.sgbm is not None:
        ref = cam.disparity_to_depth(state.sgbm)
    if ref is not None:
        rpts, _ = cam.backproject(np.where(ref <= s.max_depth, ref, 0), mask)
        client.scene.add_point_cloud("/cloud/reference", rpts.astype(np.float32), REFERENCE_COLOR,
                                     point_size=s.point_size, precision="float32", wxyz=CAM_TO_WORLD_WXYZ)
    else:
        client.scene.add_frame("/cloud/reference", show_axes=False)
    fov = 2 * np.arctan2(cam.height / 2, cam.fy)
    # thin lines: viser's default (0.02 world units) is a quarter of this 8 cm frustum and hid the
    # cloud behind a thick black frame in the initial 3-D view
    client.scene.add_camera_frustum("/cloud/camera", fov=float(fov), aspect=cam.width / cam.height, scale=FRUSTUM,
                                    thickness=0.002, image=fr.left[::4, ::4], format="jpeg", wxyz=CAM_TO_WORLD_WXYZ)


VIEWS_3D = ("front", "side", "top", "reset")  # the 3D tab's "View from" buttons
FRUSTUM = 0.08  # the camera frustum's scale (viser: its volume's cube root), metres


def frustum_depth(cam) -> float:
    """How far the drawn frustum (and the left image on it) reaches along the line of sight: viser
    scales the pyramid of half-sizes (tan(fov/2) * aspect, tan(fov/2), 1) to a volume of FRUSTUM^3."""
    y = cam.height / 2 / cam.fy
    return FRUSTUM / float(np.cbrt(y * y * cam.width / cam.height / 3.0))
HOME_3D = ((0.0, 0.3, 0.35), (0.0, 0.0, -0.8))  # the 3-D view's first aim (position, look_at), world metres


def cloud_frame(state: ClientState, max_depth: float) -> tuple[np.ndarray, np.ndarray]:
    """The shown cloud's median point and its flattest direction (the table's normal on a table-top
    scene, turned towards the camera), in world coordinates (camera x, -y, -z); 0.8 m ahead and +y
    when nothing is within ``max_depth``."""
    b = state.bundle
    home = np.array(HOME_3D[1]), np.array([0.0, 1.0, 0.0])
    if b is None:
        return home
    depth = np.where(b.depth <= max_depth, b.depth, 0)
    mask = np.zeros(depth.shape, bool)
    mask[::4, ::4] = True
    pts, _ = b.camera.backproject(depth, mask)
    if len(pts) < 3:
        return home
    pts = pts * np.array([1.0, -1.0, -1.0])
    centre = np.median(pts, axis=0)
    _, _, vt = np.linalg.svd(pts - pts.mean(0), full_matrices=False)
    normal = vt[-1] if np.dot(vt[-1], -centre) > 0 else -vt[-1]
    return centre, normal


def view_3d(name: str, centre: np.ndarray, normal: np.ndarray, front: float = 0.2) -> tuple[tuple, tuple, tuple]:
    """(position, look_at, up) for a "View from" preset: front (from just ahead of the left camera's
    frustum, as the camera sees the scene), side (along the table from the camera's right, edge-on:
    its flatness and what stands on it), top (down the table's normal, the far edge up) or reset (the
    first 3-D view). ``front``: the front view's distance from the camera, past its frustum. Orbiting
    then turns about ``up``: the table's normal for side and top."""
    if name == "reset":
        return (*HOME_3D, (0.0, 1.0, 0.0))
    c, n = np.asarray(centre, float), np.asarray(normal, float)
    dist = max(float(np.linalg.norm(c)), 1e-6)
    r = max(0.4, 1.1 * dist)  # as far from the centre as the camera is, or more
    if name == "front":
        return tuple(c * min(front, 0.5 * dist) / dist), tuple(c), (0.0, 1.0, 0.0)
    ahead = c - np.dot(c, n) * n  # the line of sight within the table: the top view's up
    ahead /= max(float(np.linalg.norm(ahead)), 1e-6)
    if name == "top":
        return tuple(c + r * n), tuple(c), tuple(ahead)
    x = np.cross(ahead, n)  # the camera's right, within the table
    return tuple(c + r * x + 0.05 * r * n), tuple(c), tuple(n)


def show_mode(client: viser.ClientHandle, mode: str, shape: tuple[int, int]) -> None:
    """Switch between the 2-D image grid and the 3-D point cloud, moving the viewer's camera."""
    client.scene.add_frame("/images", show_axes=False, visible=mode == "2D")
    image_plane.forget(client.scene, "/images")  # its panels are sent again with the next redraw
    client.scene.add_frame("/cloud", show_axes=False, visible=mode == "3D")
    if mode == "2D":
        aim_camera(client, lambda: fit_camera(client, layout_bounds(shape), FOV_2D), FOV_2D)
    else:
        aim_camera(client, lambda: HOME_3D, FOV_3D)


def refresh(client: viser.ClientHandle, state: ClientState, s: DisplaySettings) -> dict[str, np.ndarray]:
    """Everything for the current prediction in one batched message; returns the 2-D panels shown."""
    with client.atomic():
        if s.mode == "3D":
            show_cloud(client, state, s)  # the image planes are hidden: they are redrawn on the way back
            return {}
        return show_images(client, state, s)
