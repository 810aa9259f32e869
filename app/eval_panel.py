"""The Eval tab of one browser tab: run the STIOS protocol on the chosen sensor, list its frames worst
first, jump to one."""

from __future__ import annotations

from typing import Protocol

import viser

from instr.stios import StiosDataset

from .inference import NetworkInput
from .state import AppContext, eval_key


class EvalHost(Protocol):
    """What the panel reads of its tab (``panels.TabUI``): the client, the shared context, the
    chosen dataset, sensor, surface, frame and network input."""

    client: viser.ClientHandle
    ctx: AppContext
    dataset: viser.GuiDropdownHandle
    sensor: viser.GuiDropdownHandle
    surface: viser.GuiDropdownHandle
    frame: viser.GuiDropdownHandle

    def input_size(self) -> NetworkInput: ...

    def _ds(self) -> StiosDataset: ...


class EvalPanel:
    """Built inside the tab's Eval tab; reads the dataset, sensor and network input from ``ui``."""

    def __init__(self, ui: EvalHost):
        self.ui = ui
        gui = ui.client.gui
        run = gui.add_button("Evaluate this sensor (STIOS protocol)")
        self.worst = gui.add_dropdown("Frames, worst first", ["-"])
        self.info = gui.add_markdown("")
        run.on_click(lambda _: self.run())
        self.worst.on_update(lambda _: self.jump_to_worst())

    def key(self) -> str:
        ui = self.ui
        return eval_key(ui.dataset.value, ui.sensor.value, ui.input_size().label)

    def run(self) -> None:
        from instr.eval.evaluate import evaluate

        from .notify import notify_error

        ui = self.ui
        ds, sensor, key, size = ui._ds(), ui.sensor.value, self.key(), ui.input_size()
        service = ui.ctx.service
        note = ui.client.add_notification("Evaluating", key, loading=True, with_close_button=False)

        def job():
            with service._lock:
                service.use_input(size)
                return evaluate(service.predictor, ds.root, sensor, with_sgbm=False, progress=False)

        def done(f) -> None:
            note.remove()
            try:
                res = f.result()
            except Exception as exc:
                notify_error(ui.client, "Evaluation failed", exc)
                return
            ui.ctx.eval_results[key] = res["per_frame"]
            self.fill()

        service._pool.submit(job).add_done_callback(done)

    def fill(self) -> None:
        """The frame list and summary of this dataset/sensor's evaluation, or why there is none."""
        ui, key = self.ui, self.key()
        rows = ui.ctx.eval_results.get(key)
        if not rows:
            self.worst.options = ["-"]
            has_gt = any(f.gt is not None for f in ui._ds().frames if f.sensor == ui.sensor.value)
            self.info.content = (f"not evaluated yet: {key}" if has_gt else
                                 f"{key} has no ground truth: nothing to evaluate")
            return
        n = len(rows)
        lines = [f"{key}, {n} frames:",
                 f"INSTR mIoU **{100 * sum(r['iou'] for r in rows) / n:.1f}**, F1 **{100 * sum(r['f1'] for r in rows) / n:.1f}**"]
        base = [r for r in rows if "baseline_iou" in r]
        if base:
            bi = 100 * sum(r["baseline_iou"] for r in base) / len(base)
            bf = 100 * sum(r["baseline_f1"] for r in base) / len(base)
            lines.append(f"classical baseline (SGBM + table plane) mIoU **{bi:.1f}**, F1 **{bf:.1f}**")
        self.info.content = "  \n".join(lines)
        rows = sorted(rows, key=lambda r: r["iou"])
        self.worst.options = ["-"] + [f"{r['frame']}  IoU {100 * r['iou']:.1f}" for r in rows]

    def jump_to_worst(self) -> None:
        if self.worst.value == "-":
            return
        ui = self.ui
        sensor, surface, name = self.worst.value.split()[0].split("/")
        if ui.sensor.value != sensor:
            ui.sensor.value = sensor
        if ui.surface.value != surface:
            ui.surface.value = surface
        if ui.frame.value != name:
            ui.frame.value = name
