"""The per-tab GUI: input, camera, display, attention, 3-D and evaluation panels, wired as closures."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import viser

from instr.camera import CAMERA_PRESETS, Camera, CameraError
from instr.eval.baseline import padded_sgbm
from instr.image_io import ImageError, decode_image
from instr.model.correlation import max_disparity_for
from instr.model.presets import format_sizes

from . import compose, fate_view
from .compare_controls import CompareControls
from .eval_panel import EvalPanel
from .image_plane import aim_camera
from .inference import NetworkInput, next_pair
from .notify import notify_error
from .scene_view import (
    ERROR_MAP,
    FOV_3D,
    MEAN_OF_LAYERS,
    VIEWS_3D,
    DisplaySettings,
    cloud_frame,
    frustum_depth,
    layer_label,
    layer_value,
    refresh,
    show_mode,
    view_3d,
)
from .select_controls import SelectionControls
from .share_controls import add_share_buttons
from .state import AppContext, ClientState, FrameInput
from .tab_text import disparity_lines, instance_label, refine_note, upload_status

UPLOADED = "(uploaded pair)"  # the Frame dropdown's entry while an uploaded pair is shown


class TabUI:
    """Builds one tab's panels; holds only GUI handles. Tab state lives in ``ClientState``."""

    def __init__(self, client: viser.ClientHandle, ctx: AppContext, state: ClientState):
        self.client, self.ctx, self.state = client, ctx, state
        self.lock = threading.Lock()
        # Predictions are drawn here, in order, not on the inference thread that finished them: the
        # first answer's drawing (100-300 ms) would otherwise hold back the full read behind it.
        self._draws = ThreadPoolExecutor(max_workers=1, thread_name_prefix="instr-draw")
        self.closed = False  # the tab's page is gone
        gui = client.gui
        tabs = gui.add_tab_group()
        n_layers = ctx.service.num_layers
        q = ctx.service.predictor.model.num_queries

        with tabs.add_tab("Input", viser.Icon.PHOTO):
            names = list(ctx.datasets)
            self.dataset = gui.add_dropdown("Dataset", names, initial_value=names[0])
            self.sensor = gui.add_dropdown("Sensor", ["-"])
            self.surface = gui.add_dropdown("Surface", ["-"])
            self.frame = gui.add_dropdown("Frame", ["-"])
            prev_next = gui.add_button_group("Browse", ["Previous", "Next"])
            gui.add_markdown("**Upload a rectified pair** (camera YAML optional)")
            up_left = gui.add_upload_button("Left image", mime_type="image/*")
            up_right = gui.add_upload_button("Right image", mime_type="image/*")
            up_cam = gui.add_upload_button("Camera YAML", mime_type="*/*")
            run_uploads = gui.add_button("Run on uploaded pair")
            self.status = gui.add_markdown("")

        with tabs.add_tab("Camera", viser.Icon.CAMERA):
            self.cam_preset = gui.add_dropdown("Preset", ["frame", *CAMERA_PRESETS, "custom"], initial_value="frame")
            self.fx = gui.add_number("fx (px)", 541.14, min=1.0, step=0.01)
            self.fy = gui.add_number("fy (px)", 541.14, min=1.0, step=0.01)
            self.cx = gui.add_number("cx (px)", 320.0, step=0.01)
            self.cy = gui.add_number("cy (px)", 240.0, step=0.01)
            self.baseline = gui.add_number("baseline (m)", 0.065, min=1e-4, step=0.0001)
            apply_cam = gui.add_button("Apply and re-run")
            self.adapt_info = gui.add_markdown("")
            self._inputs = {c.label: c for c in ctx.service.input_choices}
            sizes, predictor = list(self._inputs), ctx.service.predictor
            self.net_size = gui.add_dropdown("Network input", sizes, initial_value=sizes[0],
                                             disabled=len(sizes) == 1)
            gui.add_markdown(f"The pair is resized to this for the network; {sizes[0]} is these weights' "
                             "default" + (", 192x256 the fast choice" if "192x256" in sizes[1:] else "")
                             + ". With a + the network also runs at the other sizes (and, mirrored, on both "
                             "views flipped and swapped) and the masks are their matched mean (one more pass "
                             "each)" + refine_note(predictor.refine, predictor.mask_refiner is not None) + ".")
            gui.add_markdown(f"**These weights' read:** {predictor.read.describe()}")

        with tabs.add_tab("Display", viser.Icon.EYE):
            self.opacity = gui.add_slider("Mask opacity", 0.0, 1.0, 0.05, 0.5)
            self.threshold = gui.add_slider("Score threshold", 0.0, 1.0, 0.05, 0.5)
            self.errors = gui.add_checkbox("Show each object's fate vs gt", False,
                                           hint="Colours each gt object by what became of it (found, merged, "
                                                "split, partial, missed) and predictions on no object blue, "
                                                "outlines every prediction, and shows the gt objects with their "
                                                "ids in place of the right view.")
            self.map_kind = gui.add_dropdown("Map", ["disparity", "depth", ERROR_MAP], initial_value="disparity",
                                             hint="disparity error: |INSTR - gt| in px where the frame has gt "
                                                  "depth, else |INSTR - SGBM| where SGBM answers")
            self.map_range = gui.add_vector2("Map range (0 0 = auto)", (0.0, 0.0), step=0.1)
            self.metrics = gui.add_markdown("")
            self.fate_legend = gui.add_html("", visible=False)
            self.fate_list = gui.add_markdown("")  # what became of each gt object, the errors first
            self.select = SelectionControls(self)
            add_share_buttons(self)
            self.instance_folder = gui.add_folder("Instances")
            self.toggles: list = []

        with tabs.add_tab("Attention", viser.Icon.FOCUS_2):
            self.layer = gui.add_dropdown("Decoder layer", [*(str(i) for i in range(n_layers)), MEAN_OF_LAYERS],
                                          initial_value=layer_label(ctx.service.mask_read))
            self.head = gui.add_dropdown("Head", ["mean", *[str(i) for i in range(8)]], initial_value="mean")
            self.query = gui.add_slider("Query", 0, q - 1, 1, 0)
            self.compare = CompareControls(self)
            self.large_gallery = gui.add_checkbox("Large gallery", False,
                                                  hint="Every query's attention map alone over the whole 2-D "
                                                       "view, in tiles about 200 px wide")
            gui.add_markdown("The 2-D view shows the chosen query over the left image (top right) and every "
                             "query's map (bottom right; framed in its instance colour where it found an object). "
                             f"Masks come from the chosen decoder layer too; \"{MEAN_OF_LAYERS}\" averages every "
                             f"layer's masks, each layer's queries matched to layer {ctx.service.mask_layer}'s "
                             f"(whose attention it shows). These weights read "
                             f"\"{layer_label(ctx.service.mask_read)}\" by default; with a + Network input "
                             "(Camera tab) that choice averages the masks of every input too.")

        with tabs.add_tab("3D", viser.Icon.CUBE):
            self.mode = gui.add_button_group("View", ["2D", "3D"])
            self.view_from = gui.add_button_group("View from", list(VIEWS_3D))
            self.point_size = gui.add_slider("Point size", 0.0005, 0.01, 0.0005, 0.003)
            self.cloud_colors = gui.add_dropdown("Colours", ["rgb", "instances"], initial_value="rgb")
            self.reference_cloud = gui.add_dropdown("Reference cloud", ["none", "sgbm", "gt"], initial_value="none")
            self.max_depth = gui.add_slider("Max depth (m)", 0.2, 10.0, 0.1, 3.0)
            self.max_disagreement = gui.add_slider(
                "Max disagreement (px)", 0.0, 20.0, 0.5, 0.0,
                hint="Hide the points whose disparity the main and the mirrored pass disagree on by more than "
                     "this, and those only one of them sees (0: every point). Needs a +mirrored Network input "
                     "(Camera tab).")

        with tabs.add_tab("Eval", viser.Icon.CHART_BAR):
            self.eval = EvalPanel(self)

        self.settings_mode = "2D"
        self._wire(prev_next, up_left, up_right, up_cam, run_uploads, apply_cam)
        self._fill_sensors()

    # --------------------------------------------------------------------------- settings
    def settings(self) -> DisplaySettings:
        lo, hi = self.map_range.value
        return DisplaySettings(
            opacity=self.opacity.value, score_threshold=self.threshold.value, layer=layer_value(self.layer.value),
            head=None if self.head.value == "mean" else int(self.head.value), query=int(self.query.value),
            show_errors=self.errors.value, map_kind=self.map_kind.value, map_min=lo, map_max=hi,
            mode=self.settings_mode, point_size=self.point_size.value, cloud_colors=self.cloud_colors.value,
            reference_cloud=self.reference_cloud.value, max_depth=self.max_depth.value,
            max_disagreement=self.max_disagreement.value, large_gallery=self.large_gallery.value,
            compare=self.compare.dropdown.value)

    # ----------------------------------------------------------------------------- wiring
    def _wire(self, prev_next, up_left, up_right, up_cam, run_uploads, apply_cam) -> None:
        redraw = lambda _: self.redraw()  # noqa: E731
        for h in (self.opacity, self.threshold, self.errors, self.map_kind, self.map_range, self.layer, self.head,
                  self.query, self.large_gallery, self.point_size, self.cloud_colors, self.reference_cloud, self.max_depth,
                  self.max_disagreement):
            h.on_update(redraw)
        self.threshold.on_update(lambda _: self.update_panels())
        self.layer.on_update(lambda _: self.update_panels())
        self.head.on_update(lambda _: self.update_panels())
        self.dataset.on_update(lambda _: self._fill_sensors())
        self.sensor.on_update(lambda _: self._fill_surfaces())
        self.surface.on_update(lambda _: self._fill_frames())
        self.frame.on_update(lambda _: self.load_selected())
        self.reference_cloud.on_update(lambda _: self._ensure_sgbm())

        @prev_next.on_click
        def _(event) -> None:
            opts = self._frame_names()
            i = opts.index(self.frame.value) if self.frame.value in opts else -1 if event.target.value == "Next" else 0
            self.frame.value = opts[(i + (1 if event.target.value == "Next" else -1)) % len(opts)]

        @self.mode.on_click
        def _(event) -> None:
            self.settings_mode = event.target.value
            fr = self.state.frame
            show_mode(self.client, self.settings_mode, fr.left.shape[:2] if fr else (480, 640))
            self.redraw()

        @self.view_from.on_click
        def _(event) -> None:
            if self.settings_mode != "3D":
                self.settings_mode = "3D"
                show_mode(self.client, "3D", self.state.frame.left.shape[:2] if self.state.frame else (480, 640))
                self.redraw()
            b = self.state.bundle
            front = 0.2 if b is None else frustum_depth(b.camera) + 0.02  # just past the frustum's image
            position, look_at, up = view_3d(event.target.value, *cloud_frame(self.state, self.max_depth.value), front)
            aim_camera(self.client, lambda: (position, look_at), FOV_3D, up)

        def on_upload(which: str):
            def handler(event) -> None:
                f = event.target.value
                try:
                    if which == "camera":
                        self.state.upload_camera = Camera.from_yaml_text(f.content, f.name)
                    else:
                        img = decode_image(f.content, f.name)
                        setattr(self.state, f"upload_{which}", img)
                    self.state.upload_names[which] = f.name
                except (ImageError, CameraError, ValueError, Exception) as exc:  # noqa: B014
                    notify_error(self.client, f"Bad {which} upload", exc)
                self.status.content = upload_status(self.state.upload_names)
            return handler

        up_left.on_upload(on_upload("left"))
        up_right.on_upload(on_upload("right"))
        up_cam.on_upload(on_upload("camera"))

        @run_uploads.on_click
        def _(_) -> None:
            s = self.state
            if s.upload_left is None or s.upload_right is None:
                self.client.add_notification("Upload both images", "a left and a right image are needed",
                                             color="yellow", auto_close_seconds=5.0)
                return
            if s.upload_left.shape != s.upload_right.shape:
                notify_error(self.client, "Mismatched pair", ValueError(
                    f"left is {s.upload_left.shape[1]}x{s.upload_left.shape[0]}, right is "
                    f"{s.upload_right.shape[1]}x{s.upload_right.shape[0]}"))
                return
            h, w = s.upload_left.shape[:2]
            cam = (s.upload_camera or Camera.preset("rc_visard")).scaled(w, h)
            names = {"left": "left image", "right": "right image", **s.upload_names}
            label = f"upload: {names['left']} + {names['right']}"
            self.frame.options = [*self._frame_names(), UPLOADED]
            self.frame.value = UPLOADED  # the dropdown says what is shown; choosing a frame goes back
            self.set_frame(FrameInput(s.upload_left, s.upload_right, cam, label=label))
            camera = f"camera {names['camera']}" if s.upload_camera is not None else "the rc_visard preset's camera"
            self.status.content = f"**showing** {names['left']} (left) + {names['right']} (right), {w}x{h}, {camera}"

        @apply_cam.on_click
        def _(_) -> None:
            fr = self.state.frame
            if fr is None:
                return
            try:
                cam = self.camera_from_panel(fr)
            except CameraError as exc:
                notify_error(self.client, "Bad camera", exc)
                return
            self.set_frame(replace(fr, camera=cam))

        self.cam_preset.on_update(lambda _: self._preset_to_fields())

        @self.net_size.on_update
        def _(_) -> None:
            fr = self.state.frame
            if fr is not None:
                self.set_frame(replace(fr))  # a new input for the same pair and camera
            self.eval.fill()

    # ------------------------------------------------------------------------- browsing
    def _ds(self):
        return self.ctx.datasets[self.dataset.value]

    def _fill_sensors(self) -> None:
        sensors = sorted(self._ds().sensors(), key=lambda n: (n not in CAMERA_PRESETS, n))
        self.sensor.options = sensors
        self.sensor.value = sensors[0]
        self._fill_surfaces()

    def _fill_surfaces(self) -> None:
        surfaces = self._ds().surfaces(self.sensor.value)
        self.surface.options = surfaces
        self.surface.value = surfaces[0]
        self._fill_frames()
        self.eval.fill()

    def _frame_names(self) -> list[str]:
        return self._ds().frame_names(self.sensor.value, self.surface.value)

    def _fill_frames(self) -> None:
        names = self._frame_names()
        self.frame.options = names
        if self.frame.value != names[0]:
            self.frame.value = names[0]  # triggers load_selected
        else:
            self.load_selected()

    def load_selected(self) -> None:
        if self.frame.value == UPLOADED:
            return  # the uploaded pair is shown (set by Run on uploaded pair)
        key = f"{self.sensor.value}/{self.surface.value}/{self.frame.value}"
        label = f"{self.dataset.value}: {key}"
        if self.state.frame is not None and self.state.frame.label == label:
            return  # already open (the dropdowns' chained updates ask again): keep it, and its camera
        try:
            fr = self._ds().load(self._ds().find(key))
        except Exception as exc:  # a broken file in the user's folder must not take the tab down
            notify_error(self.client, f"Cannot load {key}", exc)
            return
        self.set_frame(FrameInput(fr.left, fr.right, fr.camera, fr.gt, fr.depth, label, key))
        self.status.content = f"**showing** {label}"

    # ------------------------------------------------------------------------ inference
    def set_frame(self, frame: FrameInput) -> None:
        self.state.frame, self.state.sgbm, self.state.bundle, self.state.drawn = frame, None, None, None
        self.state.hidden, self.state.selected, self.state.single_pass = set(), None, None
        if frame.camera == frame.own_camera and self.cam_preset.value != "frame":
            self.cam_preset.value = "frame"  # a frame opened with its own calibration
        self._camera_to_fields(frame.camera)
        show_mode(self.client, self.settings_mode, frame.left.shape[:2])
        self.run()  # queued first: the network starts while the new images are drawn
        self.redraw()  # the new images at once; the prediction's panels follow when it is done

    def run(self) -> None:
        """Predict the frame: the single-pass read first when the chosen read takes more (shown as soon as
        it exists, marked as such), then the chosen read replaces it. Both come from the server's cache
        when any tab predicted this pair before."""
        fr = self.state.frame
        if fr is None:
            return
        service, chosen = self.ctx.service, self.input_size()
        quick = service.quick_input(chosen)
        key = service.key(fr.left, fr.right, fr.camera, chosen)  # the pixels hashed once for both questions
        if service.cache.get(key) is not None:
            quick, note = None, None  # the answer is there: no notice, no first answer
        else:
            note = self.client.add_notification("Running INSTR", fr.label, loading=True, with_close_button=False)
            if service.cache.running(key):
                quick = None  # prefetched or another tab's, already running: its end comes before a first answer would
        if quick is not None:
            service.submit(fr.left, fr.right, fr.camera, quick).add_done_callback(
                lambda f: self._draw(self._show_prediction, fr, f, False))

        def done(f) -> None:
            if note is not None:
                note.remove()
            self._show_prediction(fr, f, True)

        service.submit(fr.left, fr.right, fr.camera, chosen).add_done_callback(lambda f: self._draw(done, f))

    def _draw(self, fn, *args) -> None:
        """Run ``fn`` on this tab's drawing thread (a closed tab draws nothing)."""
        try:
            self._draws.submit(fn, *args)
        except RuntimeError:
            pass

    def close(self) -> None:
        """The tab's browser page is gone: its drawing thread ends once idle."""
        self.closed = True  # a prefetch it scheduled finds it gone
        self._draws.shutdown(wait=False, cancel_futures=True)

    def _show_prediction(self, fr: FrameInput, f, final: bool) -> None:
        """Show a finished prediction of ``fr`` unless the user moved on, or (a first answer) the chosen
        read is already shown."""
        with self.lock:
            if self.state.frame is not fr or (not final and self.state.bundle is not None):
                return
            try:
                bundle = f.result()
            except Exception as exc:
                notify_error(self.client, "Prediction failed", exc)
                return
            self.state.bundle = bundle
        self._ensure_sgbm(redraw=False)
        self.redraw()
        self.update_panels()
        self.state.drawn = bundle
        if final and self.ctx.recorder is not None:
            self.ctx.recorder.log_bundle(self.state)
        if final:
            self._prefetch_next(fr)

    def _prefetch_next(self, fr: FrameInput) -> None:
        """The frames Next opens, predicted with this tab's read while the user looks at this one
        (``ModelService.prefetch_later``), so that Next shows its full read at once."""
        if fr.key is None:
            return  # an uploaded pair has no next frame

        def pair(ahead: int):
            sensor, surface, _ = fr.key.split("/")
            if self.closed or self.state.frame is not fr or (sensor, surface) != (self.sensor.value, self.surface.value):
                return None  # the user has moved on
            return next_pair(self._ds(), fr.key, ahead)

        self.ctx.service.prefetch_later(pair, self.input_size())

    def _needs_sgbm(self) -> bool:
        """SGBM is the reference panel's map when the frame has no gt depth, and the cloud's on request."""
        fr = self.state.frame
        return fr is not None and (fr.depth is None or self.reference_cloud.value == "sgbm")

    def _ensure_sgbm(self, redraw: bool = True) -> None:
        fr = self.state.frame
        if fr is not None and self.state.sgbm is None and self._needs_sgbm():
            # padded on the left by the search range, so the left columns get a disparity too
            sgbm = padded_sgbm(fr.left, fr.right, max_disparity=min(256, fr.left.shape[1] // 2))
            if self.state.frame is fr:  # not a frame the user has left meanwhile
                self.state.sgbm = sgbm
        if redraw:
            self.redraw()

    def redraw(self) -> None:
        if self.state.frame is not None:
            with self.lock:
                self.state.shown = refresh(self.client, self.state, self.settings())

    def update_panels(self) -> None:
        b, fr = self.state.bundle, self.state.frame
        if b is None or fr is None:
            return
        s = self.settings()
        inst = b.instances(s.score_threshold, s.layer)
        ious = compose.matched_ious(inst, fr.gt) if fr.gt is not None else {}
        net = b.network.label if b.network else format_sizes((tuple(b.logits.shape[-2:]),))  # what the network ran on
        lines = [f"**{fr.label}** · {len(inst.scores)} instances · {b.latency_ms:.0f} ms at {net}"]
        if b.network is not None and b.network != self.input_size():
            # a first answer is on screen for about a second: its masks only, so that its figures
            # (scores, fates, toggles: 100-450 ms on 2 cores) do not hold back the full read's
            self.metrics.content = (lines[0] + f" · *first answer, the single pass: the full read "
                                    f"({self.input_size().label}) and its figures follow*")
            self.fate_list.content, self.fate_legend.visible = "", False
            self.select.clear()
            for t in self.toggles:
                t.remove()
            self.toggles = []
            return
        if fr.gt is not None:
            sc = b.frame_scores(fr.gt, s.layer)
            on = b.shown_scores(fr.gt, s.score_threshold, s.layer)
            lines.append(f"STIOS protocol (every query, sigmoid >= 0.5): mIoU **{100 * sc['iou']:.1f}** · "
                         f"F1 **{100 * sc['f1']:.1f}**")
            lines.append(f"shown (score >= {s.score_threshold:.2f}, {len(inst.scores)} masks): mIoU "
                         f"**{100 * on['iou']:.1f}** · F1 **{100 * on['f1']:.1f}**")
            fates = b.fates(fr.gt, s.score_threshold, s.layer)
            self.fate_list.content = "  \n".join(fate_view.fate_lines(fates))
        else:
            fates = None
            self.fate_list.content = ""
            lines.append("no ground truth for this frame: no mIoU / F1")
        lines += disparity_lines(b.disparity, fr, self.state.sgbm)  # after the masks' figures: they lead
        self.metrics.content = "  \n".join(lines)
        self.fate_legend.content = fate_view.legend_html(fates["counts"]) if fates else ""
        self.fate_legend.visible = fates is not None
        self.select.refresh()
        self.compare.refresh()
        fate_of = {p["id"]: p for p in fates["predictions"]} if fates else {}
        for t in self.toggles:
            t.remove()
        self.toggles = []
        with self.instance_folder:
            for k, (qid, score) in enumerate(zip(inst.query_ids, inst.scores)):
                label = instance_label(k + 1, int(qid), float(score), ious.get(int(qid)) if ious else None,
                                       fate_of.get(k + 1))
                cb = self.client.gui.add_checkbox(label, int(qid) not in self.state.hidden)

                def toggle(event, qid=int(qid)) -> None:
                    (self.state.hidden.discard if event.target.value else self.state.hidden.add)(qid)
                    self.redraw()

                cb.on_update(toggle)
                self.toggles.append(cb)

    # --------------------------------------------------------------------------- camera
    def _camera_to_fields(self, cam: Camera) -> None:
        self.fx.value, self.fy.value, self.cx.value, self.cy.value = cam.fx, cam.fy, cam.cx, cam.cy
        self.baseline.value = cam.baseline
        c1 = self.ctx.service.predictor.model.corr_layer1
        d = max_disparity_for(c1.d_max_train, cam.focal_640, cam.baseline)
        self.adapt_info.content = (f"f at 640 px = {cam.focal_640:.1f}, f·b = {cam.focal_640 * cam.baseline:.2f}: "
                                   f"level-1 range d_max = {d:.2f} px, step {d / (c1.channels - 1):.3f} px")

    def _preset_to_fields(self) -> None:
        fr = self.state.frame
        if fr is None or self.cam_preset.value in ("custom",):
            return
        cam = fr.own_camera if self.cam_preset.value == "frame" else Camera.preset(
            self.cam_preset.value, fr.left.shape[1], fr.left.shape[0])
        self._camera_to_fields(cam)

    def camera_from_panel(self, fr: FrameInput) -> Camera:
        h, w = fr.left.shape[:2]
        return Camera(float(self.fx.value), float(self.fy.value), float(self.cx.value), float(self.cy.value),
                      float(self.baseline.value), w, h)

    def settled(self) -> bool:
        """Whether the chosen read of the open frame is drawn with its figures (not only a first answer)."""
        b = self.state.bundle
        return b is not None and self.state.drawn is b and b.network == self.input_size()

    def input_size(self) -> NetworkInput:
        """What this tab runs the network on (the "Network input" choice)."""
        return self._inputs[self.net_size.value]
