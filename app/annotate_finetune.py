"""The annotator's "Fine-tune on my labels": runs `instr finetune` on the open dataset's labelled frames in
the background (``finetune_job``), shows its progress in every tab, and offers the fine-tuned weights
for the pre-labels, and the app's own weights back.

Scene tree: none (GUI only).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import viser

from instr.predictor import Predictor

from .finetune_job import FinetuneJob
from .inference import ModelService

APP_WEIGHTS = "the app's weights"
POLL_S = 1.0


def job_for(ctx) -> FinetuneJob:
    """The dataset's one job, shared by every tab (created on first use)."""
    with ctx.lock:
        root = Path(ctx.annotate_root)
        if root not in ctx.jobs:
            ctx.jobs[root] = FinetuneJob(root, ctx.service.predictor.name or "lite")
        return ctx.jobs[root]


def service_for(ctx, weights: Path) -> ModelService:
    """A model service for fine-tuned weights, loaded once per file version and kept for every tab."""
    key = f"{weights}@{weights.stat().st_mtime_ns}"
    with ctx.lock:
        if key not in ctx.services:
            ctx.services[key] = ModelService(Predictor.load(weights, fuse=True))
        return ctx.services[key]


@dataclass
class FinetuneControls:
    minutes: viser.GuiNumberHandle
    run: viser.GuiButtonGroupHandle
    bar: viser.GuiProgressBarHandle
    info: viser.GuiMarkdownHandle
    weights: viser.GuiDropdownHandle


def add_controls(ui) -> FinetuneControls:
    """The folder's controls, wired to the tab's ``AnnotateUI``; a thread follows the job while the
    tab is open."""
    gui = ui.client.gui
    job = job_for(ui.ctx)
    with gui.add_folder("Fine-tune on my labels", expand_by_default=False):
        c = FinetuneControls(
            minutes=gui.add_number("Minutes", 15.0, min=0.5, max=600.0, step=0.5,
                                   hint="the time budget of the run (it stops at it; Stop checkpoints it)"),
            run=gui.add_button_group("Fine-tune", ["Start", "Stop"]),
            bar=gui.add_progress_bar(0.0, visible=False, animated=True),
            info=gui.add_markdown("*trains the weights on every labelled frame of this dataset, in the "
                                  "background; labelling goes on*"),
            weights=gui.add_dropdown("Pre-labels from", [APP_WEIGHTS]))

    @c.run.on_click
    def _(event) -> None:
        def go():
            if event.target.value == "Start":
                job.start(c.minutes.value)
                ui.status.content = f"fine-tuning started: {c.minutes.value:g} minutes on the labelled frames"
            else:
                job.stop()
                ui.status.content = "fine-tuning: stopping (the run checkpoints; Start resumes it)"
            show(ui, c, job)
        ui.guarded(go)()

    c.weights.on_update(lambda _: ui.guarded(lambda: use_weights(ui, c))())
    threading.Thread(target=follow, args=(ui, c, job), daemon=True, name="annotate-finetune").start()
    show(ui, c, job)
    return c


def show(ui, c: FinetuneControls, job: FinetuneJob) -> None:
    """The job's state in this tab: the bar, its line, and the fine-tuned weights once written."""
    fraction, line = job.progress()
    state = job.state()
    with ui.client.atomic():
        c.bar.visible = state in ("running", "done")
        c.bar.value = 100.0 * fraction
        c.bar.animated = state == "running"
        if line:
            c.info.content = f"**{state}:** {line}" if state != "done" else line
        if state == "done":
            name = f"fine-tuned ({time.strftime('%H:%M', time.localtime(job.out.stat().st_mtime))})"
            if name not in c.weights.options:
                c.weights.options = [APP_WEIGHTS, name]  # the choice stays where it was
                ui.client.add_notification("Fine-tuned", "the fine-tuned weights are ready: choose them in "
                                           "'Pre-labels from'", color="green", auto_close_seconds=8.0)


def follow(ui, c: FinetuneControls, job: FinetuneJob) -> None:
    last = None
    while not ui.gone:
        time.sleep(POLL_S)
        now = (job.state(), job.progress())
        if now != last or now[0] == "running":
            try:
                show(ui, c, job)
            except Exception:  # the tab has gone between the check and the update
                return
            last = now


def use_weights(ui, c: FinetuneControls) -> None:
    """Pre-labels from the chosen weights, predicted again for the open frame."""
    job = job_for(ui.ctx)
    tuned = c.weights.value != APP_WEIGHTS
    if tuned and not job.out.is_file():
        c.weights.value = APP_WEIGHTS
        raise ValueError("the fine-tuned weights are gone: run the fine-tuning again")
    ui.service = service_for(ui.ctx, job.out) if tuned else ui.ctx.service
    ui.repredict()
    ui.status.content = f"pre-labels from {'the fine-tuned weights' if tuned else APP_WEIGHTS}: " \
                        f"{len(ui.s.prelabels)} predicted instances"
