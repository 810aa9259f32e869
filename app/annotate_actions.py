"""The annotator's buttons: instances, polygon, click-to-segment, stereo-fill preview, pre-labels,
history and export. Each is a small closure over the tab's ``AnnotateUI``; edits save at once."""

from __future__ import annotations

import numpy as np

from annotator import tools
from annotator.document import AnnotationError
from annotator.formats import write_coco, ycb_labels
from annotator.prelabels import place_prelabels


def wire(ui, b: dict) -> None:
    ui.sensor.on_update(lambda _: ui.guarded(ui.surfaces_changed)())
    ui.surface.on_update(lambda _: ui.guarded(ui.fill_frames)())
    ui.frame.on_update(lambda _: ui.guarded(ui.open_frame)())
    ui.opacity.on_update(lambda _: ui.guarded(ui.redraw)())
    _wire_instances(ui, b)
    _wire_tools(ui, b)

    @b["history"].on_click
    def _(event) -> None:
        def go():
            undo = event.target.value == "Undo"
            e = ui.doc.undo() if undo else ui.doc.redo()
            if e is None:
                ui.status.content = f"nothing to {'undo' if undo else 'redo'}"
                return
            ui.s.session.commit(e)
            ui.fill_instances()
            ui.redraw()
            ui.status.content = (f"saved · {'undid' if undo else 'redid'}: {e.describe()} · "
                                 f"revision {ui.doc.revision}")
        ui.guarded(go)()

    @b["coco"].on_click
    def _(_) -> None:
        def go():
            path = ui.s.session.paths["gt"].parent.parent / "coco" / f"{ui.s.session.name}.json"
            write_coco(path, ui.doc, f"left_rgb/{ui.s.session.name}.png")
            ui.status.content = f"wrote {path}"
        ui.guarded(go)()


def new_instance_id(ui) -> tuple[str, int, str]:
    """(label, id, note) for 'Add instance': the YCB object's own id when it is free, else the
    lowest free id, and a note that says which was taken."""
    doc = ui.doc
    if ui.label_scheme.value == "custom":
        iid = doc.next_id()
        return ui.custom.value, iid, f"id {iid}"
    want = int(ui.ycb.value.split(":")[0])
    label = ycb_labels()[want]
    if all(i.id != want for i in doc.instances):
        return label, want, f"id {want} (the YCB id)"
    iid = doc.next_id()
    return label, iid, f"id {iid} (YCB id {want} is already used in this frame)"


def _wire_instances(ui, b: dict) -> None:
    @b["add"].on_click
    def _(_) -> None:
        def go():
            label, iid, note = new_instance_id(ui)
            inst = ui.doc.add_instance(label, iid)
            ui.s.session.commit()
            ui.fill_instances(select=inst.id)
            ui.status.content = f"added '{label}' as {note}"
        ui.guarded(go)()

    def rename() -> None:
        iid = ui.selected()
        ui.doc.rename(iid, ui.custom.value if ui.label_scheme.value == "custom" else ycb_labels()[
            int(ui.ycb.value.split(":")[0])])
        ui.s.session.commit()
        ui.fill_instances(select=iid)

    b["rename"].on_click(lambda _: ui.guarded(rename)())

    @b["order"].on_click
    def _(event) -> None:
        def go():
            iid = ui.selected()
            ui.doc.move(iid, 1 if event.target.value == "Bring forward" else -1)
            ui.s.session.commit()
            ui.fill_instances(select=iid)
            ui.redraw()
        ui.guarded(go)()

    def delete() -> None:
        ui.doc.delete_instance(ui.selected())
        ui.s.session.commit()
        ui.fill_instances()
        ui.redraw()

    b["delete"].on_click(lambda _: ui.guarded(delete)())

    @b["prelabel"].on_click
    def _(event) -> None:
        ui.guarded(accept_prelabels)(ui, event.target.value == "All")


def accept_prelabels(ui, every: bool) -> None:
    """Add INSTR's predicted masks as instances (``annotator.prelabels``): only unlabelled pixels
    unless 'Paint over other instances' is on; one that mostly covers an instance is skipped."""
    if every:
        masks = ui.s.prelabels
    elif ui.pre_sel.value == "-":
        raise AnnotationError("choose a predicted instance first")
    else:
        masks = [ui.s.prelabels[int(ui.pre_sel.value.split()[0]) - 1]]
    result = place_prelabels(ui.doc, masks, paint_over=ui.overwrite.value)
    if result.added:
        ui.commit(ui.doc.undo_stack[-1], "prelabel")
        ui.fill_instances(select=result.added[-1])
    ui.status.content = result.summary() + (f" · saved · revision {ui.doc.revision}" if result.added else "")


def accept_object(ui) -> None:
    """The clicked object as a new instance (only unlabelled pixels unless 'Paint over' is on)."""
    region = ui.s.preview if ui.s.clicker is not None else None
    if region is None or not region.any():
        raise AnnotationError("click on an object with the 'click object' tool first")
    label, iid, note = new_instance_id(ui)
    region = ui.region_for(iid, region)
    if not region.any():
        raise AnnotationError("the clicked object is labelled already (turn on 'Paint over other instances')")
    inst = ui.doc.add_instance(label, iid, mask=region)
    ui.s.preview = None
    ui.s.clicker.reset()  # the next click starts the next object
    ui.commit(ui.doc.undo_stack[-1], "click object")
    ui.fill_instances(select=inst.id)
    ui.status.content = f"saved · click object: '{label}' as {note}, {int(region.sum())} px · revision {ui.doc.revision}"


def _wire_tools(ui, b: dict) -> None:
    @b["click_object"].on_click
    def _(event) -> None:
        def go():
            if event.target.value == "Accept object":
                accept_object(ui)
            else:
                if ui.s.clicker is not None:
                    ui.s.clicker.reset()
                ui.s.preview = None
                ui.status.content = "click object: reset; click on the next object"
                ui.redraw()
        ui.guarded(go)()

    @b["close_poly"].on_click
    def _(_) -> None:
        def go():
            if len(ui.s.polygon) < 3:
                raise AnnotationError("a polygon needs at least 3 vertices: click on the image with the polygon tool")
            region = tools.polygon_region(ui.s.left.shape[:2], ui.s.polygon)
            ui.s.polygon = []
            ui.paint(region, "polygon")
            ui.draw_pending()
        ui.guarded(go)()

    @b["poly_edit"].on_click
    def _(event) -> None:
        def go():
            if event.target.value == "Clear":
                ui.s.polygon = []
            elif ui.s.polygon:
                ui.s.polygon.pop()
            ui.draw_pending()
        ui.guarded(go)()

    @b["grabcut"].on_click
    def _(_) -> None:
        def go():
            if not ui.s.clicks:
                raise AnnotationError("click on the object with the 'grabcut clicks' tool first")
            pts = np.array(ui.s.clicks)
            pad = 40 * ui.s.left.shape[1] / 640
            box = (pts[:, 0].min() - pad, pts[:, 1].min() - pad, pts[:, 0].max() + pad, pts[:, 1].max() + pad)
            region = tools.grabcut_region(ui.s.left, box, fg_points=[(round(u), round(v)) for u, v in pts])
            ui.s.clicks = []
            ui.paint(region, "grabcut")
        ui.guarded(go)()

    @b["snap"].on_click
    def _(_) -> None:
        def go():
            if ui.s.superpixels is None:
                ui.s.superpixels = tools.superpixels(ui.s.left)
            iid = ui.selected()
            snapped = ui.region_for(iid, tools.snap_to_superpixels(ui.doc.get(iid).mask, ui.s.superpixels))
            ui.commit(ui.doc.set_mask(iid, snapped, tool="snap"), "snap")
        ui.guarded(go)()

    @b["fill"].on_click
    def _(event) -> None:
        def go():
            region, ui.s.preview = ui.s.preview, None
            if event.target.value == "Discard" or region is None:
                ui.status.content = "stereo fill discarded" if region is not None else "no fill to accept"
                ui.redraw()
                return
            ui.paint(region, "stereo fill")
        ui.guarded(go)()
