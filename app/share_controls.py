"""Sharing a failure from the Display tab: the prediction shown as a zip (``app.download``: ``instr
predict``'s files, gt, every object's fate, overlays, settings) and the frame as a rerun recording
(``app.recording.frame_recording``) a colleague opens with ``rerun FILE.rrd``. Both take what the tab
shows: its threshold, decoder layer and toggles."""

from __future__ import annotations

import viser

from .download import archive_name, prediction_zip, shown_instances
from .notify import notify_error
from .recording import frame_recording


def add_share_buttons(ui) -> None:
    gui = ui.client.gui
    zip_button = gui.add_button("Download prediction (.zip)", icon=viser.Icon.DOWNLOAD,
                                hint="The instances shown (this threshold and layer, without the ones switched "
                                     "off), masks, disparity, depth, point cloud (without the points the 3D tab's "
                                     "disagreement filter hides) and camera, as instr predict writes them, with "
                                     "the gt, each object's fate and the overlays")
    rrd_button = gui.add_button("Save this frame to rerun (.rrd)", icon=viser.Icon.DOWNLOAD,
                                hint="The pair, the instances shown, depth, point cloud, every layer's attention and "
                                     "the errors against gt, as one recording: open it with `rerun FILE.rrd`")

    def shown():
        b, fr, s = ui.state.bundle, ui.state.frame, ui.settings()
        if b is None or fr is None:
            ui.client.add_notification("Nothing to download", "no prediction yet", color="yellow")
        return b, fr, s

    @zip_button.on_click
    def _(_) -> None:
        b, fr, s = shown()
        if b is None:
            return
        try:
            data = prediction_zip(b, s.score_threshold, s.layer, set(ui.state.hidden), s.max_disagreement,
                                  gt=fr.gt, opacity=s.opacity,
                                  settings={"frame": fr.key or fr.label, "weights": ui.ctx.service.predictor.name})
        except Exception as exc:  # a disk or encoder failure is reported, the server keeps running
            notify_error(ui.client, "Download failed", exc)
            return
        ui.client.send_file_download(archive_name(fr.key or fr.label), data, save_immediately=True)

    @rrd_button.on_click
    def _(_) -> None:
        b, fr, s = shown()
        if b is None:
            return
        try:
            inst = shown_instances(b.instances(s.score_threshold, s.layer, with_masks=True), set(ui.state.hidden))
            data = frame_recording(b, inst.instances, fr.gt)
        except Exception as exc:
            notify_error(ui.client, "Recording failed", exc)
            return
        name = archive_name(fr.key or fr.label).replace("_prediction.zip", ".rrd")
        ui.client.send_file_download(name, data, save_immediately=True)
