"""Annotate mode: label the left image with polygons, brush/eraser, GrabCut, superpixels, stereo fill
and INSTR pre-labels. All mask logic lives in annotator/; this file builds the panel and opens frames;
pointer input is in ``annotate_input``, buttons in ``annotate_actions``.

Scene tree: /annotate/image (the left image with labels, as on disk), /annotate/vertices,
/annotate/polygon, /annotate/stroke (work in progress, no image push).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import viser

from annotator.document import AnnotationError
from annotator.formats import ycb_labels
from annotator.session import FrameLockedError, FrameSession, read_saved
from instr import palette
from instr.palette import PALETTE

from . import annotate_actions, annotate_finetune, annotate_input, annotate_zoom
from .image_plane import ImagePlane
from .inference import next_pair
from .notify import notify_error
from .state import AppContext

TOOL_HINTS = {
    "click object": "click on an object: INSTR segments it (cyan preview); click where it spills over with "
                    "'Clicks mark' on background, on what it misses with object; 'Accept object' adds it",
    "brush": "drag over the image to paint the selected instance (width: Brush size)",
    "eraser": "drag over the image to erase the selected instance's pixels",
    "polygon": "click to place vertices, drag a vertex to move it, then press 'Commit polygon'",
    "grabcut box": "drag a box around one object: GrabCut cuts the object out of the box",
    "grabcut clicks": "click on the object (more clicks, more hints), then press 'GrabCut from clicks'",
    "superpixel": "click a superpixel to add it to the selected instance",
    "stereo fill": "click an object: its smooth-disparity, similar-colour surface is previewed in cyan; "
                   "'Accept fill' adds it",
    "select": "click a labelled object to select its instance",
}
TOOLS = list(TOOL_HINTS)
# The folders of one tool's controls, shown only while that tool is chosen (and inside them, each
# control only for its tool): the panel then fits a 1400x860 page (with all of them it ran 200 px past).
TOOL_FOLDERS = {"Polygon": ("polygon",), "Click-to-segment": ("click object", "grabcut clicks", "superpixel"),
                "Stereo fill": ("stereo fill",)}
SIZED_TOOLS = ("brush", "eraser")  # the tools that read "Brush size"
PREVIEW_COLOR = np.array(palette.PREVIEW_COLOR, np.float32)  # a colour no instance takes
WATCH_S = 1.0  # how often a read-only tab tries to take its frame over (and shows the other tab's edits)
READ_ONLY = ("**Read-only:** {why}. Nothing can be edited here; this tab becomes editable by itself when "
             "that tab closes or opens another frame.")


def saved_at(ref) -> tuple[Path, str]:
    """(surface folder, frame name): where a frame's labels are saved (``annotator.session``)."""
    return ref.left.parent.parent, ref.name


@dataclass
class AnnotateState:
    key: tuple[str, str, str] | None = None  # (sensor, surface, frame) of the open frame
    ref: object | None = None  # its instr.stios.FrameRef
    session: FrameSession | None = None
    left: np.ndarray | None = None
    right: np.ndarray | None = None
    camera: object | None = None  # instr.camera.Camera of the frame
    plane: ImagePlane | None = None
    disparity: np.ndarray | None = None  # SGBM, for the stereo fill (computed on first use)
    prelabels: list[np.ndarray] = field(default_factory=list)
    superpixels: np.ndarray | None = None
    polygon: list[tuple[float, float]] = field(default_factory=list)
    stroke: list[tuple[float, float]] = field(default_factory=list)
    drag_vertex: int | None = None
    clicks: list[tuple[float, float]] = field(default_factory=list)  # GrabCut foreground clicks
    preview: np.ndarray | None = None  # a stereo fill or a clicked object waiting for Accept / Discard
    clicker: object | None = None  # annotator.clicks.ClickSegmenter of the frame (made on the first click)
    focus: tuple[float, float] | None = None  # the last pixel clicked or drawn on (col, row): the zoom's centre
    read_only: str = ""  # why the frame cannot be edited here ("" when it can)
    readonly_doc: object | None = None
    readonly_mtime: float = 0.0  # of the gt PNG shown read-only


class AnnotateUI:
    def __init__(self, client: viser.ClientHandle, ctx: AppContext):
        self.client, self.ctx, self.s = client, ctx, AnnotateState()
        self.service = ctx.service  # what the pre-labels come from (the fine-tuned weights when chosen)
        self.ds = next(iter(ctx.datasets.values()))
        # every callback that edits or draws holds it: viser runs them on its own threads (a browser
        # event) and on the thread that sets a handle's value; re-entrant for callbacks a callback sets off
        self.lock = threading.RLock()
        # the drawn image node, kept across redraws: only its texture is replaced, so its drag binding
        # stays on the client (a re-added node rebinds late and a stroke begun meanwhile orbits the view)
        self._image: viser.ImageHandle | None = None
        self._image_plane: ImagePlane | None = None
        self._gone = False  # the tab has disconnected (or the server stops)
        self._restoring = False  # the dropdowns are being put back on the open frame
        gui = client.gui
        self.sensor = gui.add_dropdown("Sensor", self.ds.sensors())
        self.surface = gui.add_dropdown("Surface", self.ds.surfaces(self.sensor.value))
        self.frame = gui.add_dropdown("Frame", ["-"])
        self.banner = gui.add_markdown("", visible=False)
        self.tool = gui.add_dropdown("Tool", TOOLS, initial_value="brush")
        self.hint = gui.add_markdown(f"*{TOOL_HINTS['brush']}*")
        self.size = gui.add_slider("Brush size (px)", 1, 60, 1, 8)
        self.opacity = gui.add_slider("Opacity", 0.1, 1.0, 0.05, 0.5)
        annotate_zoom.add_zoom(self)
        self.overwrite = gui.add_checkbox("Paint over other instances", False,
                                          hint="off: tools only take unlabelled pixels and the selected instance's own")
        history = gui.add_button_group("History", ["Undo", "Redo"])
        with gui.add_folder("Instances"):
            self.current = gui.add_dropdown("Selected", ["-"])
            buttons = {"history": history, "add": gui.add_button("Add instance"),
                       "delete": gui.add_button("Delete selected", color="red")}
            # what a new instance is called and the stacking order: set once in a while, folded away
            with gui.add_folder("Labels, order, export", expand_by_default=False):
                self.label_scheme = gui.add_dropdown("Labels", ["YCB (STIOS)", "custom"], initial_value="YCB (STIOS)")
                self.ycb = gui.add_dropdown("YCB object", [f"{i}: {n}" for i, n in ycb_labels().items()])
                self.custom = gui.add_text("Custom label", "object")
                buttons["rename"] = gui.add_button("Rename selected")
                buttons["order"] = gui.add_button_group("Z-order", ["Bring forward", "Send back"])
                buttons["coco"] = gui.add_button("Export COCO JSON")
        self.tool_folders = {name: gui.add_folder(name) for name in TOOL_FOLDERS}
        with self.tool_folders["Polygon"]:
            buttons["close_poly"] = gui.add_button("Commit polygon")
            buttons["poly_edit"] = gui.add_button_group("Vertices", ["Delete last", "Clear"])
        with self.tool_folders["Click-to-segment"]:
            self.click_sign = gui.add_dropdown("Clicks mark", ["object", "background"], initial_value="object",
                                               hint="the 'click object' tool: what the next click marks")
            buttons["click_object"] = gui.add_button_group("Object", ["Accept object", "Reset"])
            buttons["grabcut"] = gui.add_button("GrabCut from clicks")
            buttons["snap"] = gui.add_button("Snap selected to superpixels")
        with self.tool_folders["Stereo fill"]:
            buttons["fill"] = gui.add_button_group("Preview", ["Accept fill", "Discard"])
            with gui.add_folder("Fill limits", expand_by_default=False):
                self.fill_step = gui.add_slider("Max disparity step (px)", 0.1, 3.0, 0.1, 0.4)
                self.fill_range = gui.add_slider("Max disparity range (px)", 1.0, 40.0, 0.5, 4.0)
                self.fill_color = gui.add_slider("Colour tolerance (ΔE)", 5.0, 100.0, 1.0, 20.0)
                self.fill_area = gui.add_slider("Max area (% of frame)", 1.0, 50.0, 1.0, 15.0)
        with gui.add_folder("INSTR pre-label"):
            self.pre_sel = gui.add_dropdown("Predicted instance", ["-"])
            buttons["prelabel"] = gui.add_button_group("Accept", ["Selected", "All"])
        self.finetune = annotate_finetune.add_controls(self)
        self.status = gui.add_markdown("")
        annotate_actions.wire(self, buttons)
        self.tool.on_update(lambda _: self.guarded(self._tool_changed)())
        self.tool_controls = [*((f, TOOL_FOLDERS[n]) for n, f in self.tool_folders.items()), (self.size, SIZED_TOOLS),
                              (self.click_sign, ("click object",)), (buttons["click_object"], ("click object",)),
                              (buttons["grabcut"], ("grabcut clicks",)), (buttons["snap"], ("superpixel",))]
        self._show_tool_controls()
        client.scene.on_click()(annotate_input.on_click(self))
        self.fill_frames()

    # ---------------------------------------------------------------------------- frames
    def dropdown_key(self) -> tuple[str, str, str]:
        return self.sensor.value, self.surface.value, self.frame.value

    def frame_names(self, sensor: str, surface: str) -> list[str]:
        return self.ds.frame_names(sensor, surface)

    def fill_frames(self) -> None:
        if self._restoring:
            return
        # a frame name the surface lacks moves to its first, whose callback opens it
        self.frame.options = self.frame_names(self.sensor.value, self.surface.value)
        self.open_frame()  # nothing to do when that callback opened it already

    def surfaces_changed(self) -> None:
        if self._restoring:
            return
        self.surface.options = self.ds.surfaces(self.sensor.value)
        self.fill_frames()

    def open_frame(self) -> None:
        """Open the frame the dropdowns name. A frame that cannot be opened leaves the open one open
        and the dropdowns on it, with the error shown: no edit reaches a frame the user did not choose."""
        key = self.dropdown_key()
        if self._restoring or key == self.s.key or "-" in key:
            return
        try:
            ref = self.ds.find("/".join(key))
            fr = self.ds.load(ref)
            shape = fr.left.shape[:2]
            state = AnnotateState(key=key, ref=ref, left=fr.left, right=fr.right, camera=fr.camera,
                                  plane=ImagePlane((0.0, 0.0), 1.0, shape))
            try:
                state.session = self._session(ref, shape)
            except FrameLockedError as exc:
                state.read_only = str(exc)
                state.readonly_doc, state.readonly_mtime = read_saved(*saved_at(ref))
        except (ValueError, OSError) as exc:
            self._back_to_open_frame()
            notify_error(self.client, f"Cannot open frame {'/'.join(key)}", exc)
            where = f"frame {'/'.join(self.s.key)} stays open" if self.s.key else "no frame is open"
            self.status.content = f"**could not open {'/'.join(key)}:** {str(exc).splitlines()[0]} · {where}"
            return
        self._release()
        self.s = state
        self._show_read_only()
        annotate_zoom.aim(self)
        self._predict(fr)
        self.redraw()
        self.fill_instances()
        self.status.content = f"opened {'/'.join(key)}" + (" (read-only)" if state.read_only else "")
        self._prefetch_next(state)
        if state.read_only:
            threading.Thread(target=self._watch, args=(state,), daemon=True, name="annotate-watch").start()

    def _prefetch_next(self, state: AnnotateState) -> None:
        """The next frames of the surface, predicted while the user labels this one
        (``ModelService.prefetch_later``): their pre-labels and clicks are then there when they open."""

        def pair(ahead: int):
            if self.s is not state or self._gone:
                return None  # the user has moved on
            return next_pair(self.ds, "/".join(state.key), ahead)

        self.service.prefetch_later(pair)

    def _session(self, ref, shape: tuple[int, int]) -> FrameSession:
        return FrameSession(*saved_at(ref), shape, who=f"tab {self.client.client_id}",
                            scheme="custom" if self.label_scheme.value == "custom" else "ycb")

    def _back_to_open_frame(self) -> None:
        """Put the dropdowns back on the open frame (their callbacks find it open and do nothing)."""
        if self.s.key is None:
            return
        sensor, surface, frame = self.s.key
        self._restoring = True  # the callbacks these assignments set off (synchronously) do nothing
        try:
            self.sensor.value = sensor
            self.surface.options = self.ds.surfaces(sensor)
            self.surface.value = surface
            self.frame.options = self.frame_names(sensor, surface)
            self.frame.value = frame
        finally:
            self._restoring = False

    def _show_read_only(self) -> None:
        why = self.s.read_only
        self.banner.content = READ_ONLY.format(why=why.rstrip(".")) if why else ""
        self.banner.visible = bool(why)

    def _watch(self, state: AnnotateState) -> None:
        """While the tab shows ``state`` read-only: take the frame over as soon as its lock is free,
        and meanwhile show the other tab's saved edits."""
        while True:
            time.sleep(WATCH_S)
            with self.lock:
                if self._gone or self.s is not state or not state.read_only:
                    return
                try:
                    state.session = self._session(state.ref, state.left.shape[:2])
                except FrameLockedError:
                    doc, mtime = read_saved(*saved_at(state.ref))
                    if mtime != state.readonly_mtime:
                        state.readonly_doc, state.readonly_mtime = doc, mtime
                        self.redraw()
                    continue
                except (ValueError, OSError) as exc:  # the other tab left a file we cannot read: say so, stay
                    state.read_only = f"the saved labels cannot be read ({str(exc).splitlines()[0]})"
                    self._show_read_only()
                    return
                state.read_only, state.readonly_doc = "", None
                self._show_read_only()
                self.fill_instances()
                self.redraw()
                self.status.content = f"{'/'.join(state.key)} is editable now (the other tab let it go)"
                self.client.add_notification("Editable", f"frame {'/'.join(state.key)} is yours to edit now",
                                             color="green", auto_close_seconds=6.0)
                return

    def _release(self) -> None:
        if self.s.session is not None:
            self.s.session.close()
            self.s.session = None

    def close(self) -> None:
        """The tab has gone (disconnect, shutdown): release its frame lock and stop watching."""
        with self.lock:
            self._gone = True
            self._release()

    @property
    def gone(self) -> bool:
        return self._gone

    def repredict(self) -> None:
        """The open frame's pre-labels again (after the weights were changed)."""
        if self.s.left is not None:
            self._predict(self.s)

    def _predict(self, fr) -> None:
        """Pre-labels for a frame (anything with left, right and camera)."""
        try:
            b = self.service.predict(fr.left, fr.right, fr.camera)
        except Exception as exc:
            notify_error(self.client, "INSTR pre-label unavailable", exc)
            return
        inst = b.instances(0.5, with_masks=True)
        self.s.prelabels = list(inst.masks)
        self.pre_sel.options = ["-"] + [f"{k + 1} (score {sc:.2f})" for k, sc in enumerate(inst.scores)]

    # ---------------------------------------------------------------------------- helpers
    @property
    def doc(self):
        """The open frame's document, for an edit: refused while the frame is read-only here, and
        whenever the dropdowns name another frame than the open one."""
        if self.s.read_only:
            raise AnnotationError(f"read-only: {self.s.read_only}; this tab becomes editable when that tab "
                                  "closes or opens another frame")
        if self.s.session is None:
            raise AnnotationError("no frame is open: choose a frame")
        if self.dropdown_key() != self.s.key:
            raise AnnotationError(f"the dropdowns name {'/'.join(self.dropdown_key())} but "
                                  f"{'/'.join(self.s.key)} is open: choose the frame again")
        return self.s.session.doc

    def selected(self) -> int:
        self.doc  # noqa: B018 (a read-only tab says so first, not "select an instance")
        v = self.current.value
        if v == "-":
            raise AnnotationError("add or select an instance first")
        return int(v.split(":")[0])

    def fill_instances(self, select: int | None = None) -> None:
        if self.s.session is None:
            self.current.options = ["-"]
            return
        opts = [f"{i.id}: {i.label}" for i in reversed(self.doc.instances)] or ["-"]
        self.current.options = opts
        if select is not None:
            self.current.value = next(o for o in opts if o.startswith(f"{select}:"))

    def region_for(self, iid: int, region: np.ndarray) -> np.ndarray:
        """A tool's region, less other instances' pixels unless the user paints over them."""
        if self.overwrite.value:
            return region
        others = np.zeros(region.shape, bool)
        for inst in self.doc.instances:
            if inst.id != iid:
                others |= inst.mask
        return region & ~others

    def paint(self, region: np.ndarray, tool: str, erase: bool = False) -> None:
        iid = self.selected()
        self.commit(self.doc.paint(iid, region if erase else self.region_for(iid, region), erase=erase, tool=tool), tool)

    def commit(self, edit, tool: str) -> None:
        """Save at once (atomic), refresh the overlay, log the edit."""
        if edit is None:
            self.status.content = f"{tool}: nothing changed"
            self.redraw()
            return
        self.s.session.commit(edit)
        if self.ctx.recorder is not None:
            self.ctx.recorder.log_edit(tool, edit.instance, edit.pixels)
        self.status.content = f"saved · {edit.describe()} · revision {self.s.session.doc.revision}"
        self.redraw()

    def guarded(self, fn):
        def run(*args) -> None:
            try:
                with self.lock:
                    fn(*args)
            except (AnnotationError, ValueError, FrameLockedError) as exc:
                notify_error(self.client, "Annotation", exc)
        return run

    def _tool_changed(self) -> None:
        self.hint.content = f"*{TOOL_HINTS[self.tool.value]}*"
        self._show_tool_controls()
        self.s.stroke = []
        self.draw_pending()

    def _show_tool_controls(self) -> None:
        """Only the chosen tool's controls (the brush size for the tools that paint)."""
        with self.client.atomic():
            for handle, tools in self.tool_controls:
                handle.visible = self.tool.value in tools

    # ---------------------------------------------------------------------------- drawing
    def overlay(self) -> np.ndarray:
        img = self.s.left.astype(np.float32)
        doc = self.s.session.doc if self.s.session else self.s.readonly_doc
        if doc is not None:
            flat = doc.flatten()
            fg = flat > 0
            a = self.opacity.value
            img[fg] = (1 - a) * img[fg] + a * PALETTE[flat[fg]]
        if self.s.preview is not None:
            p = self.s.preview
            img[p] = 0.45 * img[p] + 0.55 * PREVIEW_COLOR
        return img.clip(0, 255).astype(np.uint8)

    def redraw(self) -> None:
        with self.client.atomic():
            if self._image is not None and self._image_plane == self.s.plane:
                self._image.image = self.overlay()
            else:  # first frame, or a frame of another size: a new node with its own drag binding
                self._image = self.s.plane.show(self.client.scene, "/annotate/image", self.overlay(),
                                                jpeg_quality=90)
                self._image.on_drag("left")(annotate_input.on_drag(self))
                self._image_plane = self.s.plane
            self.draw_pending()

    def draw_pending(self) -> None:
        """In-progress polygon vertices and brush strokes as light scene nodes (no image push)."""
        scene, plane = self.client.scene, self.s.plane
        pts = self.s.polygon
        if pts:
            world = np.array([plane.world_from_pixel(u, v, 0.002) for u, v in pts], np.float32)
            scene.add_point_cloud("/annotate/vertices", world, (255, 255, 0), point_size=0.012)
            segs = np.stack([world, np.roll(world, -1, 0)], 1) if len(world) > 2 else np.stack([world[:-1], world[1:]], 1)
            if len(segs):
                scene.add_line_segments("/annotate/polygon", segs, (255, 255, 0), thickness=2.0,
                                        thickness_units="screen")
        else:
            scene.add_frame("/annotate/vertices", show_axes=False, visible=False)
            scene.add_frame("/annotate/polygon", show_axes=False, visible=False)
        if len(self.s.stroke) > 1:
            world = np.array([plane.world_from_pixel(u, v, 0.002) for u, v in self.s.stroke], np.float32)
            if self.tool.value == "grabcut box":
                (x0, y0, z), (x1, y1, _) = world[0], world[-1]
                corners = np.array([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)], np.float32)
                segs, color = np.stack([corners, np.roll(corners, -1, 0)], 1), (255, 255, 0)
            else:
                segs = np.stack([world[:-1], world[1:]], 1)
                color = (255, 80, 80) if self.tool.value == "eraser" else (80, 255, 80)
            scene.add_line_segments("/annotate/stroke", segs, color, thickness=max(2.0, self.size.value / 2),
                                    thickness_units="screen")
        else:
            scene.add_frame("/annotate/stroke", show_axes=False, visible=False)
