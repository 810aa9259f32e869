"""Pointer input of the annotator: a click or drag on the displayed image becomes the image pixel under
the pointer (``ImagePlane``), and the current tool turns it into a region of the selected instance.

``click_at`` and ``drag_at`` take image pixels (col, row), pixel centres at integers; they are also
the entry points for server-side tests.
"""

from __future__ import annotations

import time

import numpy as np

from annotator import tools
from annotator.document import AnnotationError
from instr.eval.sgbm import sgbm_disparity


def on_click(ui):
    """Scene-wide click callback (the image itself registers only a drag, so it is not highlighted on
    hover): the ray is intersected with the image plane."""
    def handler(event) -> None:
        if ui.s.plane is None:
            return
        px = ui.s.plane.pixel_from_ray(event.ray_origin, event.ray_direction)
        if px is not None:
            ui.guarded(click_at)(ui, px)
    return handler


def on_drag(ui):
    def handler(event) -> None:
        plane = ui.s.plane
        cam = ui.client.camera.position
        px = plane.pixel_from_view_point(cam, event.end_position, clip=True)
        start = plane.pixel_from_view_point(cam, event.start_position, clip=True)
        ui.guarded(drag_at)(ui, event.phase, px, start)
    return handler


def click_at(ui, px: tuple[float, float]) -> None:
    tool, (u, v) = ui.tool.value, px
    s = ui.s
    s.focus = (u, v)
    ui.doc  # noqa: B018 (every tool edits: a read-only tab says why nothing happens)
    if tool == "polygon":
        s.polygon.append((u, v))
        ui.draw_pending()
    elif tool == "grabcut clicks":
        s.clicks.append((u, v))
        ui.status.content = f"{len(s.clicks)} foreground clicks; press 'GrabCut from clicks'"
    elif tool == "select":
        iid = ui.doc.instance_at(int(round(v)), int(round(u)))
        if iid is not None:
            ui.fill_instances(select=iid)
    elif tool == "superpixel":
        if s.superpixels is None:
            s.superpixels = tools.superpixels(s.left)
        ui.paint(tools.superpixel_at(s.superpixels, u, v), "superpixel")
    elif tool == "stereo fill":
        preview_fill(ui, (u, v))
    elif tool == "click object":
        click_object(ui, (u, v))
    elif tool in ("brush", "eraser"):
        stroke(ui, [(u, v)])


def click_object(ui, px: tuple[float, float]) -> None:
    """One click of the click-to-segment tool (``annotator.clicks``): the object's mask is previewed;
    'Accept object' adds it as a new instance."""
    s = ui.s
    if s.clicker is None:
        s.clicker = ui.service.click_segmenter(s.left, s.right, s.camera)
    positive = ui.click_sign.value == "object"
    t0 = time.perf_counter()
    mask = s.clicker.click(px[1], px[0], positive)
    ms = 1000 * (time.perf_counter() - t0)
    s.preview = mask if mask.any() else None
    n = len(s.clicker.clicks)
    ui.status.content = (f"click object: {n} click{'s' * (n != 1)}, {int(mask.sum())} px ({ms:.0f} ms); "
                         "'Accept object' adds it, 'Reset' starts over")
    ui.redraw()


def preview_fill(ui, seed: tuple[float, float]) -> None:
    """Grow the stereo fill from a click and show it; nothing is written until 'Accept fill'."""
    s = ui.s
    iid = ui.selected()
    if s.disparity is None:
        s.disparity = sgbm_disparity(s.left, s.right, max_disparity=min(256, s.left.shape[1] // 2))
    scale = s.left.shape[1] / 640  # the sliders are in px at 640 width
    for tighten in (1.0, 0.7, 0.5):  # too large: the same cues, tighter, before giving up
        region = tools.stereo_fill(s.disparity, seed, s.left, max_step=ui.fill_step.value * scale * tighten,
                                   max_total=ui.fill_range.value * scale * tighten,
                                   color_tol=ui.fill_color.value * tighten)
        region = ui.region_for(iid, region)
        frac = region.mean()
        if frac * 100 <= ui.fill_area.value:
            break
    if frac * 100 > ui.fill_area.value:
        s.preview = None
        ui.redraw()
        raise AnnotationError(f"the fill would cover {100 * frac:.0f}% of the frame (max {ui.fill_area.value:.0f}%): "
                              "lower the disparity range or colour tolerance, or use another tool")
    if region.sum() < max(20, 2e-4 * region.size):
        raise AnnotationError(f"the fill found only {int(region.sum())} px here (another instance, no disparity, or "
                              "a multi-coloured surface): raise the colour tolerance or use another tool")
    s.preview = region
    note = "" if tighten == 1.0 else f" (cues tightened x{tighten} to stay under the max area)"
    ui.status.content = (f"stereo fill preview: {int(region.sum())} px ({100 * frac:.1f}%){note}; "
                         "Accept fill or Discard")
    ui.redraw()


def drag_at(ui, phase: str, px, start=None) -> None:
    s, tool = ui.s, ui.tool.value
    if s.read_only or s.session is None:  # say why once, when the drag begins
        if phase == "start":
            ui.doc  # noqa: B018 (raises the reason)
        return
    if tool == "polygon":
        _drag_vertex(ui, phase, px, start)
        return
    if tool not in ("brush", "eraser", "grabcut box"):
        return
    if px is not None:
        s.focus = px
    if phase == "start":
        s.stroke = [p for p in (start, px) if p is not None]
    elif px is not None:
        s.stroke.append(px)
    if phase != "end":
        ui.draw_pending()
        return
    pts, s.stroke = s.stroke, []
    if tool == "grabcut box" and len(pts) >= 2:
        (u0, v0), (u1, v1) = pts[0], pts[-1]
        box = (round(min(u0, u1)), round(min(v0, v1)), round(max(u0, u1)) + 1, round(max(v0, v1)) + 1)
        region = tools.grabcut_region(s.left, box)
        if not region.any():
            ui.draw_pending()
            raise AnnotationError("GrabCut found no object in that box: drag a box around one object")
        ui.paint(region, "grabcut")
    elif pts:
        stroke(ui, pts)
    ui.draw_pending()


def _drag_vertex(ui, phase: str, px, start) -> None:
    s = ui.s
    if phase == "start" and start is not None and s.polygon:
        d = [np.hypot(u - start[0], v - start[1]) for u, v in s.polygon]
        i = int(np.argmin(d))
        s.drag_vertex = i if d[i] < 12 * s.left.shape[1] / 640 else None
    if s.drag_vertex is not None and px is not None:
        s.polygon[s.drag_vertex] = px
        ui.draw_pending()
    if phase == "end":
        s.drag_vertex = None


def stroke(ui, pts: list[tuple[float, float]]) -> None:
    erase = ui.tool.value == "eraser"
    region = tools.stroke_region(ui.s.left.shape[:2], pts, ui.size.value / 2)
    ui.paint(region, "eraser" if erase else "brush", erase=erase)
