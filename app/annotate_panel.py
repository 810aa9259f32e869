"""Annotate mode: label the left image with polygons, brush/eraser, GrabCut, superpixels, stereo fill
and INSTR pre-labels. All mask logic lives in annotator/; this file only wires viser to it."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
import viser

from annotator import tools
from annotator.document import AnnotationError
from annotator.formats import read_stios, write_coco, ycb_labels
from annotator.session import FrameLockedError, FrameSession
from instr.palette import PALETTE

from .panels import notify_error
from .scene_view import IMAGE_W, image_layout, pixel_from_ray, pixel_from_world, place_camera
from .state import AppContext

TOOLS = ["brush", "eraser", "polygon", "grabcut box", "grabcut clicks", "superpixel", "stereo fill", "select"]


@dataclass
class AnnotateState:
    session: FrameSession | None = None
    left: np.ndarray | None = None
    right: np.ndarray | None = None
    disparity: np.ndarray | None = None
    prelabels: list[np.ndarray] = field(default_factory=list)
    superpixels: np.ndarray | None = None
    polygon: list[tuple[float, float]] = field(default_factory=list)
    stroke: list[tuple[float, float]] = field(default_factory=list)
    drag_vertex: int | None = None
    clicks: list[tuple[float, float]] = field(default_factory=list)  # GrabCut foreground clicks
    read_only: bool = False


class AnnotateUI:
    def __init__(self, client: viser.ClientHandle, ctx: AppContext):
        self.client, self.ctx, self.s = client, ctx, AnnotateState()
        self.ds = next(iter(ctx.datasets.values()))
        self.lock = threading.Lock()
        gui = client.gui
        self.sensor = gui.add_dropdown("Sensor", self.ds.sensors())
        self.surface = gui.add_dropdown("Surface", self.ds.surfaces(self.sensor.value))
        self.frame = gui.add_dropdown("Frame", ["-"])
        self.tool = gui.add_dropdown("Tool", TOOLS, initial_value="brush")
        self.size = gui.add_slider("Brush size (px)", 1, 60, 1, 8)
        self.opacity = gui.add_slider("Opacity", 0.1, 1.0, 0.05, 0.5)
        with gui.add_folder("Instances"):
            self.current = gui.add_dropdown("Selected", ["-"])
            self.label_scheme = gui.add_dropdown("Labels", ["YCB (STIOS)", "custom"], initial_value="YCB (STIOS)")
            self.ycb = gui.add_dropdown("YCB object", [f"{i}: {n}" for i, n in ycb_labels().items()])
            self.custom = gui.add_text("Custom label", "object")
            add = gui.add_button("Add instance")
            rename = gui.add_button("Rename selected")
            order = gui.add_button_group("Z-order", ["Bring forward", "Send back"])
            delete = gui.add_button("Delete selected", color="red")
        with gui.add_folder("Polygon"):
            close_poly = gui.add_button("Commit polygon")
            poly_edit = gui.add_button_group("Vertices", ["Delete last", "Clear"])
        with gui.add_folder("Click-to-segment"):
            run_grabcut = gui.add_button("GrabCut from clicks")
            snap = gui.add_button("Snap selected to superpixels")
        with gui.add_folder("INSTR pre-label"):
            self.pre_sel = gui.add_dropdown("Predicted instance", ["-"])
            pre_buttons = gui.add_button_group("Accept", ["Selected", "All"])
        history = gui.add_button_group("History", ["Undo", "Redo"])
        coco = gui.add_button("Export COCO JSON")
        self.status = gui.add_markdown("")
        self._wire(add, rename, order, delete, close_poly, poly_edit, pre_buttons, history, coco)
        self._wire_segment(run_grabcut, snap)
        self._fill_frames()

    # ---------------------------------------------------------------------------- frames
    def _fill_frames(self) -> None:
        names = [f.name for f in self.ds.frames if f.sensor == self.sensor.value and f.surface == self.surface.value]
        self.frame.options = names
        if self.frame.value != names[0]:
            self.frame.value = names[0]
        else:
            self.open_frame()

    def open_frame(self) -> None:
        ref = self.ds.find(f"{self.sensor.value}/{self.surface.value}/{self.frame.value}")
        fr = self.ds.load(ref)
        if self.s.session is not None:
            self.s.session.close()
        self.s = AnnotateState(left=fr.left, right=fr.right)
        surface_dir = ref.left.parent.parent
        try:
            self.s.session = FrameSession(surface_dir, ref.name, fr.left.shape[:2],
                                          scheme="custom" if self.label_scheme.value == "custom" else "ycb")
        except FrameLockedError as exc:
            self.s.read_only = True
            self.client.add_notification("Read-only", str(exc), color="yellow", auto_close_seconds=10.0)
            self.s.session = None
            self._readonly_doc = read_stios(ref.gt) if ref.gt else None
        h, w = fr.left.shape[:2]
        cx, cy = image_layout(h / w)["left"]
        place_camera(self.client, (cx, cy, 1.1), (cx, cy, 0.0))
        self._predict(fr)
        self.redraw()
        self._fill_instances()

    def _predict(self, fr) -> None:
        try:
            b = self.ctx.service.predict(fr.left, fr.right, fr.camera)
        except Exception as exc:
            notify_error(self.client, "INSTR pre-label unavailable", exc)
            return
        self.s.disparity = b.disparity
        inst = b.instances(0.5, with_masks=True)
        self.s.prelabels = list(inst.masks)
        self.pre_sel.options = ["-"] + [f"{k + 1} (score {sc:.2f})" for k, sc in enumerate(inst.scores)]

    # ---------------------------------------------------------------------------- helpers
    @property
    def doc(self):
        if self.s.session is None:
            raise AnnotationError("this frame is read-only (open in another tab)")
        return self.s.session.doc

    def selected(self) -> int:
        v = self.current.value
        if v == "-":
            raise AnnotationError("add or select an instance first")
        return int(v.split(":")[0])

    def _fill_instances(self, select: int | None = None) -> None:
        if self.s.session is None:
            self.current.options = ["-"]
            return
        opts = [f"{i.id}: {i.label}" for i in reversed(self.doc.instances)] or ["-"]
        self.current.options = opts
        if select is not None:
            self.current.value = next(o for o in opts if o.startswith(f"{select}:"))

    def commit(self, edit, tool: str) -> None:
        """Save at once (atomic), refresh the overlay, log the edit."""
        if edit is None:
            return
        self.s.session.commit(edit)
        if self.ctx.recorder is not None:
            self.ctx.recorder.log_edit(tool, edit.instance, edit.pixels)
        self.status.content = f"saved · {tool} on {edit.instance}: {edit.pixels} px · revision {self.doc.revision}"
        self.redraw()

    def guarded(self, fn):
        def run(*args) -> None:
            try:
                with self.lock:
                    fn(*args)
            except (AnnotationError, ValueError, FrameLockedError) as exc:
                notify_error(self.client, "Annotation", exc)
        return run

    # ---------------------------------------------------------------------------- drawing
    def overlay(self) -> np.ndarray:
        img = self.s.left.astype(np.float32)
        doc = self.s.session.doc if self.s.session else getattr(self, "_readonly_doc", None)
        if doc is not None:
            flat = doc.flatten()
            fg = flat > 0
            a = self.opacity.value
            img[fg] = (1 - a) * img[fg] + a * PALETTE[flat[fg]]
        return img.clip(0, 255).astype(np.uint8)

    def _world(self, u: float, v: float) -> tuple[float, float, float]:
        h, w = self.s.left.shape[:2]
        cx, cy = image_layout(h / w)["left"]
        return (cx - IMAGE_W / 2 + u / w * IMAGE_W, cy + IMAGE_W * h / w / 2 - v / h * IMAGE_W * h / w, 0.002)

    def redraw(self) -> None:
        h, w = self.s.left.shape[:2]
        cx, cy = image_layout(h / w)["left"]
        with self.client.atomic():
            img = self.client.scene.add_image("/annotate/image", self.overlay(), IMAGE_W, IMAGE_W * h / w,
                                              format="jpeg", jpeg_quality=85, position=(cx, cy, 0.0))
            img.on_click(self._on_click)
            img.on_drag("left")(self._on_drag)
            self.draw_pending()

    def draw_pending(self) -> None:
        """In-progress polygon vertices and brush strokes as light scene nodes (no image push)."""
        pts = self.s.polygon
        if pts:
            world = np.array([self._world(u, v) for u, v in pts], np.float32)
            self.client.scene.add_point_cloud("/annotate/vertices", world, (255, 255, 0), point_size=0.012)
            segs = np.stack([world, np.roll(world, -1, 0)], 1) if len(world) > 2 else np.stack([world[:-1], world[1:]], 1)
            if len(segs):
                self.client.scene.add_line_segments("/annotate/polygon", segs, (255, 255, 0), line_width=2.0)
        else:
            self.client.scene.add_frame("/annotate/vertices", show_axes=False, visible=False)
            self.client.scene.add_frame("/annotate/polygon", show_axes=False, visible=False)
        if len(self.s.stroke) > 1:
            world = np.array([self._world(u, v) for u, v in self.s.stroke], np.float32)
            color = (255, 80, 80) if self.tool.value == "eraser" else (80, 255, 80)
            self.client.scene.add_line_segments("/annotate/stroke", np.stack([world[:-1], world[1:]], 1), color,
                                                line_width=max(2.0, self.size.value / 2))
        else:
            self.client.scene.add_frame("/annotate/stroke", show_axes=False, visible=False)

    # ---------------------------------------------------------------------------- events
    def _on_click(self, event) -> None:
        px = pixel_from_ray(event.ray_origin, event.ray_direction, self.s.left.shape[:2])
        if px is not None:
            self.guarded(self.click_at)(px)

    def click_at(self, px: tuple[float, float]) -> None:
        """A click in image pixels (col, row), also the entry point for server-side tests."""
        tool, (u, v) = self.tool.value, px
        shape = self.s.left.shape[:2]
        if tool == "polygon":
            self.s.polygon.append((u, v))
            self.draw_pending()
        elif tool == "grabcut clicks":
            self.s.clicks.append((u, v))
            self.s.polygon = []
            self.status.content = f"{len(self.s.clicks)} foreground clicks; press 'GrabCut from clicks'"
        elif tool == "select":
            iid = self.doc.instance_at(int(v), int(u))
            if iid is not None:
                self._fill_instances(select=iid)
        elif tool == "superpixel":
            if self.s.superpixels is None:
                self.s.superpixels = tools.superpixels(self.s.left)
            self.commit(self.doc.paint(self.selected(), tools.superpixel_at(self.s.superpixels, u, v),
                                       tool="superpixel"), "superpixel")
        elif tool == "stereo fill":
            if self.s.disparity is None:
                raise AnnotationError("no INSTR disparity for this frame")
            region = tools.stereo_fill(self.s.disparity, (u, v), max_step=0.5 * shape[1] / 640)
            self.commit(self.doc.paint(self.selected(), region, tool="stereo fill"), "stereo fill")
        elif tool in ("brush", "eraser"):
            self.stroke([(u, v)])

    def _on_drag(self, event) -> None:
        px = pixel_from_world(event.end_position, self.s.left.shape[:2])
        self.guarded(self.drag_at)(event.phase, px, pixel_from_world(event.start_position, self.s.left.shape[:2]))

    def drag_at(self, phase: str, px, start=None) -> None:
        tool = self.tool.value
        if tool == "polygon":
            self._drag_vertex(phase, px, start)
            return
        if phase == "start":
            self.s.stroke = [p for p in (start, px) if p is not None]
        elif px is not None:
            self.s.stroke.append(px)
        if phase != "end":
            self.draw_pending()
            return
        pts, self.s.stroke = self.s.stroke, []
        if tool == "grabcut box" and len(pts) >= 2:
            (u0, v0), (u1, v1) = pts[0], pts[-1]
            region = tools.grabcut_region(self.s.left, (u0, v0, u1, v1))
            self.commit(self.doc.paint(self.selected(), region, tool="grabcut"), "grabcut")
        elif tool in ("brush", "eraser") and pts:
            self.stroke(pts)
        self.draw_pending()

    def _drag_vertex(self, phase: str, px, start) -> None:
        if phase == "start" and start is not None and self.s.polygon:
            d = [np.hypot(u - start[0], v - start[1]) for u, v in self.s.polygon]
            i = int(np.argmin(d))
            self.s.drag_vertex = i if d[i] < 12 else None
        if self.s.drag_vertex is not None and px is not None:
            self.s.polygon[self.s.drag_vertex] = px
            self.draw_pending()
        if phase == "end":
            self.s.drag_vertex = None

    def stroke(self, pts: list[tuple[float, float]]) -> None:
        erase = self.tool.value == "eraser"
        region = tools.stroke_region(self.s.left.shape[:2], pts, self.size.value / 2)
        self.commit(self.doc.paint(self.selected(), region, erase=erase, tool="eraser" if erase else "brush"),
                    "eraser" if erase else "brush")

    # ----------------------------------------------------------------------------- wiring
    def _wire(self, add, rename, order, delete, close_poly, poly_edit, pre_buttons, history, coco) -> None:
        self.sensor.on_update(lambda _: self._surfaces())
        self.surface.on_update(lambda _: self._fill_frames())
        self.frame.on_update(lambda _: self.guarded(self.open_frame)())
        self.opacity.on_update(lambda _: self.redraw())

        def label_for_new() -> tuple[str, int | None]:
            if self.label_scheme.value == "custom":
                return self.custom.value, None
            i = int(self.ycb.value.split(":")[0])
            return ycb_labels()[i], i

        @add.on_click
        def _(_) -> None:
            def go():
                label, iid = label_for_new()
                inst = self.doc.add_instance(label, iid)
                self.s.session.commit()
                self._fill_instances(select=inst.id)
            self.guarded(go)()

        rename.on_click(lambda _: self.guarded(lambda: (self.doc.rename(self.selected(), label_for_new()[0]),
                                                        self.s.session.commit(),
                                                        self._fill_instances(select=self.selected())))())

        @order.on_click
        def _(event) -> None:
            def go():
                iid = self.selected()
                self.doc.move(iid, 1 if event.target.value == "Bring forward" else -1)
                self.s.session.commit()
                self._fill_instances(select=iid)
                self.redraw()
            self.guarded(go)()

        delete.on_click(lambda _: self.guarded(lambda: (self.doc.delete_instance(self.selected()),
                                                        self.s.session.commit(), self._fill_instances(),
                                                        self.redraw()))())

        @close_poly.on_click
        def _(_) -> None:
            def go():
                region = tools.polygon_region(self.s.left.shape[:2], self.s.polygon)
                self.s.polygon = []
                self.commit(self.doc.paint(self.selected(), region, tool="polygon"), "polygon")
                self.draw_pending()
            self.guarded(go)()

        @poly_edit.on_click
        def _(event) -> None:
            if event.target.value == "Clear":
                self.s.polygon = []
            elif self.s.polygon:
                self.s.polygon.pop()
            self.draw_pending()

        @pre_buttons.on_click
        def _(event) -> None:
            def go():
                masks = self.s.prelabels if event.target.value == "All" else (
                    [] if self.pre_sel.value == "-" else [self.s.prelabels[int(self.pre_sel.value.split()[0]) - 1]])
                last = None
                for m in masks:
                    inst = self.doc.add_instance("instr prediction")
                    last = self.doc.set_mask(inst.id, m, tool="prelabel")
                self.commit(last, "prelabel")
                self._fill_instances()
            self.guarded(go)()

        @history.on_click
        def _(event) -> None:
            def go():
                e = self.doc.undo() if event.target.value == "Undo" else self.doc.redo()
                if e is not None:
                    self.s.session.commit(e)
                    self._fill_instances()
                    self.redraw()
            self.guarded(go)()

        @coco.on_click
        def _(_) -> None:
            def go():
                path = self.s.session.paths["gt"].parent.parent / "coco" / f"{self.s.session.name}.json"
                write_coco(path, self.doc, f"left_rgb/{self.s.session.name}.png")
                self.status.content = f"wrote {path}"
            self.guarded(go)()

    def _wire_segment(self, run_grabcut, snap) -> None:
        @run_grabcut.on_click
        def _(_) -> None:
            def go():
                if not self.s.clicks:
                    raise AnnotationError("click on the object with the 'grabcut clicks' tool first")
                pts = np.array(self.s.clicks)
                pad = 40
                box = (pts[:, 0].min() - pad, pts[:, 1].min() - pad, pts[:, 0].max() + pad, pts[:, 1].max() + pad)
                region = tools.grabcut_region(self.s.left, box, fg_points=[tuple(p) for p in pts])
                self.s.clicks = []
                self.commit(self.doc.paint(self.selected(), region, tool="grabcut"), "grabcut")
            self.guarded(go)()

        @snap.on_click
        def _(_) -> None:
            def go():
                if self.s.superpixels is None:
                    self.s.superpixels = tools.superpixels(self.s.left)
                iid = self.selected()
                snapped = tools.snap_to_superpixels(self.doc.get(iid).mask, self.s.superpixels)
                self.commit(self.doc.set_mask(iid, snapped, tool="snap"), "snap")
            self.guarded(go)()

    def _surfaces(self) -> None:
        self.surface.options = self.ds.surfaces(self.sensor.value)
        self.surface.value = self.surface.options[0]
        self._fill_frames()
