"""The annotator's zoom: the image shown larger around the last place edited, for precise edits.

viser's drag is the annotator's brush, so the view cannot be panned with the mouse: the server aims the
camera. "Zoom" in / out / fit (1x = the whole image, up to 8x) frames 1/zoom of the image's width and height around the focus:
the last pixel clicked or drawn on, else the selected instance's centre, else the image centre, kept
inside the image. Clicks and drags map through the image plane (``app.image_plane``), so an edit
lands on the pixel under the pointer at any zoom.
"""

from __future__ import annotations

import numpy as np

from annotator.document import AnnotationError

from .image_plane import ImagePlane, aim_camera, fit_camera

FOV = 30.0  # degrees, as every 2-D view
MAX_ZOOM = 8.0
STEPS = {"in": lambda z: min(MAX_ZOOM, 2 * z), "out": lambda z: max(1.0, z / 2), "fit": lambda z: 1.0}


def zoomed_bounds(plane: ImagePlane, zoom: float, focus: tuple[float, float] | None
                  ) -> tuple[float, float, float, float]:
    """(left, right, bottom, top) world bounds showing 1/zoom of the image around image pixel
    ``focus`` (col, row; None: the centre), shifted to stay within the image."""
    left, right, bottom, top = plane.bounds
    if zoom <= 1.0:
        return left, right, bottom, top
    w, h = (right - left) / zoom, (top - bottom) / zoom
    h_px, w_px = plane.shape
    fx, fy, _ = plane.world_from_pixel(*(focus if focus is not None else ((w_px - 1) / 2, (h_px - 1) / 2)))
    cx = float(np.clip(fx, left + w / 2, right - w / 2))
    cy = float(np.clip(fy, bottom + h / 2, top - h / 2))
    return cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2


def focus_of(ui) -> tuple[float, float] | None:
    """The zoom's centre: the last edit, else the selected instance's centre, else None."""
    s = ui.s
    if s.focus is not None:
        return s.focus
    try:
        iid = ui.selected()
        mask = next(i.mask for i in ui.doc.instances if i.id == iid)
    except (AnnotationError, StopIteration):  # no instance selected, a read-only tab: the image centre
        return None
    rows, cols = np.nonzero(mask)
    return (float(cols.mean()), float(rows.mean())) if len(rows) else None


def aim(ui) -> None:
    """Aim the tab's camera at the open frame with the chosen zoom."""
    if ui.s.plane is None:
        return
    plane, zoom, focus = ui.s.plane, ui.zoom_level, focus_of(ui)

    def view():
        # the whole image's fit, then zoom times closer over the focus: exactly zoom times larger
        (x, y, dist), _ = fit_camera(ui.client, plane.bounds, FOV)
        if zoom <= 1.0:
            return (x, y, dist), (x, y, 0.0)
        left, right, bottom, top = zoomed_bounds(plane, zoom, focus)
        beside = (x - sum(plane.bounds[:2]) / 2) / zoom  # the control panel's share, at this zoom
        cx, cy = (left + right) / 2 + beside, (bottom + top) / 2
        return (cx, cy, dist / zoom), (cx, cy, 0.0)

    aim_camera(ui.client, view, FOV)


def add_zoom(ui) -> None:
    """The "Zoom" buttons (one row: the panel fits 1400x860): in and out by 2x between 1x and 8x, and
    fit the whole image; each aims at once."""
    ui.zoom_level = 1.0
    buttons = ui.client.gui.add_button_group(
        "Zoom", list(STEPS), hint="Shows the image larger around the last place you clicked or drew (else the "
                                  "selected instance); edits land where you point at any zoom")

    @buttons.on_click
    def _(event) -> None:
        ui.zoom_level = STEPS[event.target.value](ui.zoom_level)
        aim(ui)
        ui.status.content = f"zoom {ui.zoom_level:g}x" + ("" if ui.zoom_level == 1 else " around the last edit")
