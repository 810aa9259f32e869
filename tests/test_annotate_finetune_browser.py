"""The annotator's "Fine-tune on my labels" through the browser: it runs in the background while labelling
goes on, shows its progress, and offers the fine-tuned weights for the pre-labels (and the app's back)."""

from __future__ import annotations

import shutil
import time

from app.inference import ModelService
from app.main import DEMO
from instr.predictor import Predictor

from .test_annotate_safety_browser import choose, open_page, server
from .test_app import wait_for


def test_finetune_runs_beside_labelling_and_offers_its_weights(tmp_path, browser, lite_checkpoint):
    root = tmp_path / "labels"
    shutil.copytree(DEMO / "rc_visard", root / "rc_visard")  # three labelled frames
    service = ModelService(Predictor.load(lite_checkpoint))
    with server(root, service) as (url, tabs):
        page, ui = open_page(browser, url, tabs)
        page.get_by_text("Fine-tune on my labels").click()  # open the folder
        ui.finetune.minutes.value = 0.5
        page.get_by_role("button", name="Start").click()
        job = ui.ctx.jobs[root]
        wait_for(lambda: job.state() == "running", timeout=30, what="the run started")
        page.get_by_role("progressbar").first.wait_for(timeout=30000)
        # labelling goes on while it runs: an edit is saved at once
        state = root / "rc_visard" / "demo" / ".annotations" / "00.npz"
        t0 = time.time()
        page.get_by_role("button", name="Add instance").click()
        wait_for(lambda: state.is_file(), timeout=20, what="an edit saved during the run")
        assert time.time() - t0 < 10 and job.running()
        page.get_by_text("min left", exact=False).first.wait_for(timeout=60000)  # its progress, in the tab
        wait_for(lambda: job.state() == "done", timeout=240, what=f"the run finished ({job.last_line()})")
        wait_for(lambda: len(ui.finetune.weights.options) == 2, timeout=20, what="the weights offered")
        tuned = ui.finetune.weights.options[1]
        choose(page, "Pre-labels from", tuned)
        wait_for(lambda: ui.service is not service, timeout=60, what="pre-labels from the fine-tuned weights")
        assert ui.service.predictor.name == str(job.out)
        page.get_by_text("pre-labels from the fine-tuned weights", exact=False).wait_for(timeout=30000)
        choose(page, "Pre-labels from", "the app's weights")
        wait_for(lambda: ui.service is service, timeout=60, what="the app's weights back")
