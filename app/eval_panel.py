"""The Eval tab of one browser tab: run the STIOS protocol on the chosen sensor with progress, an ETA
and a cancel button; summarise it per surface and per fate; list its frames sorted and filtered as
the user asks; export the list as CSV; jump to a frame. A result stays when the network input
changes, marked with the read it was computed with."""

from __future__ import annotations

import csv
import io
import math
import threading
import time
from typing import Protocol

import viser

from instr.eval.fates import OBJECT_FATES, describe_counts, total_counts
from instr.stios import StiosDataset

from .inference import NetworkInput
from .state import AppContext, eval_key

SORTS = {"mIoU": ("iou", False), "F1": ("f1", False), **{f: (f, True) for f in OBJECT_FATES if f != "found"},
         "false": ("false", True), "disparity EPE": ("disp_epe", True)}  # name -> (figure, larger is worse)
ANY = "any"


class EvalCancelled(Exception):
    """The user pressed Cancel: the evaluation stops after the frame it is on."""


def _mean(rows: list[dict], key: str) -> float:
    """Percent mean of a per-frame figure over the frames where it is defined."""
    vals = [r[key] for r in rows if key in r and math.isfinite(r[key])]
    return 100 * sum(vals) / len(vals) if vals else float("nan")


def errors_of(row: dict) -> dict[str, int]:
    """A frame's error counts: each object fate but found, and the false predictions."""
    fates = row.get("fates")
    if not fates:
        return {}
    return {**{k: v for k, v in fates["counts"]["objects"].items() if k != "found"},
            "false": fates["counts"]["predictions"]["false"]}


def figure(row: dict, key: str) -> float:
    """A frame's figure by name: 'iou', 'f1', 'disp_epe' or an error class's count (NaN if undefined)."""
    if key in row:
        return float(row[key])
    return float(errors_of(row).get(key, math.nan))


def frame_label(row: dict) -> str:
    """'rc_visard/surface_00/03  IoU 41.2 · missed 1, split 1, false 2': the frame, its IoU, its errors."""
    iou = f"IoU {100 * row['iou']:.1f}" if math.isfinite(row["iou"]) else "no object"
    if not row.get("fates"):
        return f"{row['frame']}  {iou}"
    named = ", ".join(f"{k} {v}" for k, v in errors_of(row).items() if v)
    return f"{row['frame']}  {iou} · {named or 'all found'}"


def sorted_rows(rows: list[dict], sort: str, surface: str = ANY, error: str = ANY) -> list[dict]:
    """The frames worst first by ``sort`` (a ``SORTS`` name), kept to one surface and to frames with
    at least one error of class ``error`` when those are not ``ANY``; undefined figures last."""
    key, worse_high = SORTS[sort]
    rows = [r for r in rows if (surface == ANY or r.get("surface") == surface)
            and (error == ANY or errors_of(r).get(error, 0) > 0)]

    def order(r: dict) -> tuple[int, float]:
        v = figure(r, key)
        return (1, 0.0) if not math.isfinite(v) else (0, -v if worse_high else v)

    return sorted(rows, key=order)


def rows_csv(rows: list[dict]) -> bytes:
    """One line per frame: its figures and error counts (what the list shows, for a spreadsheet)."""
    buf = io.StringIO()
    w = csv.writer(buf)
    classes = [f for f in OBJECT_FATES if f != "found"] + ["false"]
    w.writerow(["frame", "surface", "miou", "f1", "num_gt", "num_pred", "found", *classes, "disp_epe_px"])
    for r in rows:
        fates = r.get("fates")
        found = fates["counts"]["objects"]["found"] if fates else ""
        errs = errors_of(r)
        cell = lambda v: "" if not math.isfinite(v) else f"{v:.4f}"  # noqa: E731
        w.writerow([r["frame"], r.get("surface", ""), cell(100 * r["iou"]), cell(100 * r["f1"]), r.get("num_gt", ""),
                    r.get("num_pred", ""), found, *(errs.get(c, "") for c in classes),
                    cell(float(r.get("disp_epe", math.nan)))])
    return buf.getvalue().encode()


def surface_lines(rows: list[dict]) -> list[str]:
    """'surface_00: mIoU 61.2 · F1 74.0 (12 frames)' per surface, when there are several."""
    surfaces = sorted({r.get("surface", "") for r in rows})
    if len(surfaces) < 2:
        return []
    out = []
    for s in surfaces:
        sub = [r for r in rows if r.get("surface", "") == s]
        out.append(f"{s}: mIoU {_mean(sub, 'iou'):.1f} · F1 {_mean(sub, 'f1'):.1f} ({len(sub)} frames)")
    return out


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
        self.run_button = gui.add_button("Evaluate this sensor (STIOS protocol)")
        self.cancel_button = gui.add_button("Cancel", color="red", visible=False)
        self.progress = gui.add_progress_bar(0.0, visible=False)
        self.progress_text = gui.add_markdown("")
        self.sort = gui.add_dropdown("Sort frames by", list(SORTS), initial_value="mIoU",
                                     hint="Worst first: lowest mIoU or F1, most errors of a class, largest EPE.")
        self.only_surface = gui.add_dropdown("Surface", [ANY])
        self.only_error = gui.add_dropdown("Frames with", [ANY, *(k for k in SORTS if k not in ("mIoU", "F1",
                                                                                             "disparity EPE"))])
        self.worst = gui.add_dropdown("Frames, worst first", ["-"])
        self.export = gui.add_button("Export the list (.csv)")
        self.info = gui.add_markdown("")
        self._cancel = threading.Event()
        self.run_button.on_click(lambda _: self.run())
        self.cancel_button.on_click(lambda _: self._cancel.set())
        for h in (self.sort, self.only_surface, self.only_error):
            h.on_update(lambda _: self.fill())
        self.worst.on_update(lambda _: self.jump_to_worst())
        self.export.on_click(lambda _: self.send_csv())

    def key(self) -> str:
        ui = self.ui
        return eval_key(ui.dataset.value, ui.sensor.value, ui.input_size().label)

    def result(self) -> tuple[str, list[dict]] | None:
        """(the key it was computed at, its rows): this network input's, else the latest of another
        input on the same dataset and sensor, else None."""
        ui = self.ui
        rows = ui.ctx.eval_results.get(self.key())
        if rows:
            return self.key(), rows
        prefix = eval_key(ui.dataset.value, ui.sensor.value, "")
        others = [k for k in ui.ctx.eval_results if k.startswith(prefix) and ui.ctx.eval_results[k]]
        return (others[-1], ui.ctx.eval_results[others[-1]]) if others else None

    def run(self) -> None:
        from instr.eval.evaluate import evaluate

        from .notify import notify_error

        ui = self.ui
        ds, sensor, key, size = ui._ds(), ui.sensor.value, self.key(), ui.input_size()
        total = sum(1 for f in ds.frames if f.sensor == sensor and f.gt is not None)
        service = ui.ctx.service
        self._cancel.clear()
        self.run_button.disabled, self.cancel_button.visible, self.progress.visible = True, True, True
        self.progress.value, self.progress_text.content = 0.0, f"evaluating {key}: waiting for the model"
        done_rows: list[dict] = []
        t0 = [time.time()]

        def on_frame(rec: dict) -> None:
            done_rows.append(rec)
            n, spent = len(done_rows), time.time() - t0[0]
            eta = spent / n * (total - n)
            self.progress.value = 100.0 * n / max(total, 1)
            self.progress_text.content = f"evaluating {key}: {n} / {total} frames, about {eta:.0f} s left"
            if self._cancel.is_set():
                raise EvalCancelled

        def job():
            with service._lock:
                t0[0] = time.time()
                service.use_input(size)
                return evaluate(service.predictor, ds.root, sensor, with_sgbm=False, progress=False, on_frame=on_frame)

        def done(f) -> None:
            self.run_button.disabled, self.cancel_button.visible, self.progress.visible = False, False, False
            try:
                res = f.result()
                ui.ctx.eval_results[key] = res["per_frame"]
                n = len(done_rows)
                self.progress_text.content = f"evaluated {n} frame{'s' * (n != 1)} in {time.time() - t0[0]:.0f} s"
            except EvalCancelled:
                ui.ctx.eval_results[key] = list(done_rows)  # what was scored is kept, and marked as partial
                self.progress_text.content = f"cancelled after {len(done_rows)} of {total} frames (listed below)"
            except Exception as exc:
                self.progress_text.content = ""
                notify_error(ui.client, "Evaluation failed", exc)
                return
            self.fill()

        service.run_job(job).add_done_callback(done)

    def fill(self) -> None:
        """The summary and frame list of this dataset/sensor's evaluation, or why there is none."""
        ui = self.ui
        found = self.result()
        if found is None:
            self.worst.options = ["-"]
            has_gt = any(f.gt is not None for f in ui._ds().frames if f.sensor == ui.sensor.value)
            self.info.content = (f"not evaluated yet: {self.key()}" if has_gt else
                                 f"{self.key()} has no ground truth: nothing to evaluate")
            return
        key, rows = found
        lines = [f"{key}, {len(rows)} frame{'s' * (len(rows) != 1)}" + ("" if key == self.key() else
                                                  f" (computed with another network input than {ui.input_size().label})"),
                 f"INSTR mIoU **{_mean(rows, 'iou'):.1f}**, F1 **{_mean(rows, 'f1'):.1f}**"]
        if any("baseline_iou" in r for r in rows):
            lines.append(f"classical baseline (SGBM + table plane) mIoU **{_mean(rows, 'baseline_iou'):.1f}**, "
                         f"F1 **{_mean(rows, 'baseline_f1'):.1f}**")
        if any("fates" in r for r in rows):
            lines.append(describe_counts(total_counts(rows)))
        lines += surface_lines(rows)
        self.info.content = "  \n".join(lines)
        surfaces = [ANY, *sorted({r.get("surface", "") for r in rows})]
        if tuple(self.only_surface.options) != tuple(surfaces):
            self.only_surface.options = surfaces
        shown = sorted_rows(rows, self.sort.value, self.only_surface.value, self.only_error.value)
        self.worst.options = ["-"] + [frame_label(r) for r in shown]

    def send_csv(self) -> None:
        found = self.result()
        if found is None:
            self.ui.client.add_notification("Nothing to export", "evaluate this sensor first", color="yellow",
                                            auto_close_seconds=5.0)
            return
        key, rows = found
        shown = sorted_rows(rows, self.sort.value, self.only_surface.value, self.only_error.value)
        name = "".join(c if c.isalnum() or c in "-_." else "_" for c in key) + ".csv"
        self.ui.client.send_file_download(name, rows_csv(shown), save_immediately=True)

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
