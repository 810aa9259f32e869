"""The Attention tab's "Compare with": another read of the frame in place of the right view, the pixels
where it puts a different object marked (``app.compare_view``), and one line saying how it differs.

Every decoder layer is decoded once per frame (the prediction holds them all), so a layer answers
from memory; the single pass is the app's first answer, taken from the server's cache, or predicted
once when the full read came from the cache without it."""

from __future__ import annotations

from . import compare_view
from .compare_view import NONE, SINGLE_PASS


class CompareControls:
    def __init__(self, ui):
        self.ui = ui
        gui = ui.client.gui
        quick = ui.ctx.service.quick_input(ui.input_size()) is not None
        self.dropdown = gui.add_dropdown(
            "Compare with", compare_view.compare_choices(ui.ctx.service.num_layers, quick), initial_value=NONE,
            hint="Shows that read's instances in place of the right view (a query keeps its colour in every read), "
                 "red where it puts a different object than the read shown")
        self.text = gui.add_markdown("")
        self._asked = None  # the frame whose single pass was asked for
        self.dropdown.on_update(lambda _: self.changed())

    def changed(self) -> None:
        self.refresh()  # first: it takes the single pass from the cache, or asks for it, when it is chosen
        self.ui.redraw()

    def _fetch_single_pass(self) -> None:
        ui, fr = self.ui, self.ui.state.frame
        service = ui.ctx.service
        quick = service.quick_input(ui.input_size())
        if fr is None or quick is None or ui.state.single_pass is not None or self._asked is fr:
            return
        self._asked = fr  # one request per frame: refresh runs again before it is done
        cached = service.cached(fr.left, fr.right, fr.camera, quick)
        if cached is not None:
            ui.state.single_pass = cached
            return

        def done(f) -> None:
            if ui.state.frame is fr and f.exception() is None:
                ui.state.single_pass = f.result()
                ui.redraw()
                self.refresh()

        self.text.content = "*predicting the single pass ...*"
        service.submit(fr.left, fr.right, fr.camera, quick).add_done_callback(lambda f: ui._draw(done, f))

    def refresh(self) -> None:
        """The line for the current frame, threshold and layer."""
        ui, s = self.ui, self.ui.settings()
        b = ui.state.bundle
        if b is None or s.compare == NONE or not ui.settled():
            self.text.content = ""
            return
        if s.compare == SINGLE_PASS and ui.ctx.service.quick_input(ui.input_size()) is None:
            self.text.content = "the read shown is a single pass itself"
            return
        if s.compare == SINGLE_PASS and ui.state.single_pass is None:
            self._fetch_single_pass()
        other = compare_view.other_read(s.compare, b, ui.state.single_pass, s.score_threshold)
        if other is None:
            return
        shown = b.instances(s.score_threshold, s.layer)
        d = compare_view.difference(shown.instances, other.instances)
        self.text.content = compare_view.summary(s.compare, shown, other, d)
