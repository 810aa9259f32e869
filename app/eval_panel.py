"""The Eval tab of one browser tab: run the STIOS protocol on the chosen sensor, list its frames worst
first, jump to one."""

from __future__ import annotations

import math
from typing import Protocol

import viser

from instr.eval.fates import describe_counts, total_counts
from instr.stios import StiosDataset

from .inference import NetworkInput
from .state import AppContext, eval_key


def _mean(rows: list[dict], key: str) -> float:
    """Percent mean of a per-frame figure over the frames where it is defined."""
    vals = [r[key] for r in rows if key in r and math.isfinite(r[key])]
    return 100 * sum(vals) / len(vals) if vals else float("nan")


def frame_label(row: dict) -> str:
    """'rc_visard/surface_00/03  IoU 41.2 · missed 1, split 1, false 2': the frame, its IoU, its errors."""
    iou = f"IoU {100 * row['iou']:.1f}" if math.isfinite(row["iou"]) else "no object"
    fates = row.get("fates")
    if not fates:
        return f"{row['frame']}  {iou}"
    errors = {**{k: v for k, v in fates["counts"]["objects"].items() if k != "found"},
              "false": fates["counts"]["predictions"]["false"]}
    named = ", ".join(f"{k} {v}" for k, v in errors.items() if v)
    return f"{row['frame']}  {iou} · {named or 'all found'}"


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
                 f"INSTR mIoU **{_mean(rows, 'iou'):.1f}**, F1 **{_mean(rows, 'f1'):.1f}**"]
        if any("baseline_iou" in r for r in rows):
            lines.append(f"classical baseline (SGBM + table plane) mIoU **{_mean(rows, 'baseline_iou'):.1f}**, "
                         f"F1 **{_mean(rows, 'baseline_f1'):.1f}**")
        if any("fates" in r for r in rows):
            lines.append(describe_counts(total_counts(rows)))
        self.info.content = "  \n".join(lines)
        # worst first; a frame with no object (IoU undefined) after the others
        rows = sorted(rows, key=lambda r: r["iou"] if math.isfinite(r["iou"]) else 2.0)
        self.worst.options = ["-"] + [frame_label(r) for r in rows]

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
