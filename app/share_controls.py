"""Sharing a failure from the Display tab: the prediction shown as a zip (``app.download``: ``instr
predict``'s files, gt, every object's fate, overlays, settings) and the frame as a rerun recording
(``app.recording.frame_recording``) a colleague opens with ``rerun FILE.rrd``. Both take what the tab
shows: its threshold, decoder layer and toggles."""

from __future__ import annotations

import viser

from .download import frame_stem, prediction_zip, shown_instances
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

    def send(make, name: str, failure: str) -> None:
        """Build the file from what the tab shows and send it; a failure is reported, the server keeps running."""
        b, fr, s = ui.state.bundle, ui.state.frame, ui.settings()
        if b is None or fr is None:
            ui.client.add_notification("Nothing to download", "no prediction yet", color="yellow")
            return
        try:
            data = make(b, fr, s)
        except Exception as exc:  # a disk or encoder failure
            notify_error(ui.client, failure, exc)
            return
        ui.client.send_file_download(name.format(stem=frame_stem(fr.key or fr.label)), data, save_immediately=True)

    def zipped(b, fr, s) -> bytes:
        return prediction_zip(b, s.score_threshold, s.layer, set(ui.state.hidden), s.max_disagreement, gt=fr.gt,
                              opacity=s.opacity,
                              settings={"frame": fr.key or fr.label, "weights": ui.ctx.service.predictor.name})

    def recorded(b, fr, s) -> bytes:
        inst = shown_instances(b.instances(s.score_threshold, s.layer, with_masks=True), set(ui.state.hidden))
        return frame_recording(b, inst.instances, fr.gt)

    zip_button.on_click(lambda _: send(zipped, "{stem}_prediction.zip", "Download failed"))
    rrd_button.on_click(lambda _: send(recorded, "{stem}.rrd", "Recording failed"))
