"""Click an object in the 2-D view (or choose it in the Display tab's "Select" list) to select it and
its counterpart: the predicted instance and the gt object(s) it answers, outlined on the left,
attention, disparity and gt panels with the rest dimmed, the query's attention shown, and one line
that says what became of it (``app.selection``)."""

from __future__ import annotations

from . import selection
from .scene_view import GRID, panel_layout

NONE = "none"
CLICKABLE = tuple(n for row in GRID for n in row if n != "gallery")  # the panels at the frame's size


class SelectionControls:
    """The "Select" dropdown and the selection's line in the Display tab, and the 2-D view's clicks."""

    def __init__(self, ui):
        self.ui = ui
        gui = ui.client.gui
        self.dropdown = gui.add_dropdown("Select", [NONE], initial_value=NONE,
                                         hint="Or click an object in the 2-D view: a predicted instance or a gt "
                                              "object (missed objects are listed here)")
        self.text = gui.add_markdown("")
        self._targets: dict[str, tuple[str, int]] = {}
        self._quiet = False  # set while the server itself changes the dropdown
        self.last_click: tuple[str, tuple[float, float]] | None = None  # (panel, image pixel) of the last click
        self.dropdown.on_update(lambda _: None if self._quiet else self.choose(self._targets.get(self.dropdown.value)))
        ui.client.scene.on_click()(self._on_click)

    def _on_click(self, event) -> None:
        ui = self.ui
        fr, b, s = ui.state.frame, ui.state.bundle, ui.settings()
        if fr is None or b is None or s.mode != "2D" or s.large_gallery:
            return
        for name, plane in panel_layout(fr.left.shape[:2]).items():
            if name not in CLICKABLE:
                continue
            px = plane.pixel_from_ray(event.ray_origin, event.ray_direction)
            if px is not None:
                self.last_click = (name, px)
                self.choose(selection.pick(b.instances(s.score_threshold, s.layer), fr.gt, *px))
                return

    def choose(self, target: tuple[str, int] | None) -> None:
        """Select ``target`` (None: clear), show its query's attention, redraw."""
        ui = self.ui
        ui.state.selected = target
        sel = self.refresh()
        if sel is not None and sel.query is not None and int(ui.query.value) != sel.query:
            ui.query.value = sel.query  # its on_update redraws
        else:
            ui.redraw()

    def _resolved(self) -> selection.Selection | None:
        ui, s = self.ui, self.ui.settings()
        fr = ui.state.frame
        return selection.current(ui.state.bundle, None if fr is None else fr.gt, ui.state.selected, s.score_threshold, s.layer)

    def clear(self) -> None:
        """No entries while a first answer is shown: its figures are not computed."""
        self._targets, self.text.content = {}, ""
        self._set_options([NONE], NONE)

    def refresh(self) -> selection.Selection | None:
        """The dropdown's entries for this read and the selection's line (after a new prediction,
        threshold or layer); returns the selection resolved."""
        ui, s = self.ui, self.ui.settings()
        b, fr = ui.state.bundle, ui.state.frame
        if b is None or fr is None:
            self.clear()
            return None
        inst = b.instances(s.score_threshold, s.layer)
        self._targets = selection.choices(inst, b.fates(fr.gt, s.score_threshold, s.layer) if fr.gt is not None
                                          else None)
        label = next((k for k, t in self._targets.items() if t == ui.state.selected), NONE)
        self._set_options([NONE, *self._targets], label)
        sel = self._resolved()
        self.text.content = f"**Selected:** {sel.text}" if sel is not None else ""
        return sel

    def _set_options(self, options: list[str], value: str) -> None:
        self._quiet = True
        try:
            if list(self.dropdown.options) != options:
                self.dropdown.options = options
            if self.dropdown.value != value:
                self.dropdown.value = value
        finally:
            self._quiet = False
