"""Server-side time from a finished prediction (app) or a committed edit (annotator) until every
scene/GUI message for it is queued to the browser, at 640x480 and 2208x1242 (ZED).

    python benchmarks/bench_ui_latency.py

A headless Chromium tab is connected so the messages really go out over the websocket.
"""

from __future__ import annotations

import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotator.session import FrameSession  # noqa: E402
from app.inference import ModelService  # noqa: E402
from app.main import DEMO, build_server  # noqa: E402
from app.scene_view import refresh  # noqa: E402
from app.state import AppContext, ClientState, FrameInput  # noqa: E402
from instr.camera import Camera  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402


def port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def median_ms(fn, n: int = 7) -> float:
    fn()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1000 * float(np.median(ts))


def main() -> None:
    from playwright.sync_api import sync_playwright

    ctx = AppContext(ModelService(Predictor.load("lite")), {"demo": StiosDataset(DEMO)})
    p = port()
    server, tabs = build_server(ctx, "127.0.0.1", p)
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path="/usr/bin/chromium", args=["--headless", "--no-sandbox",
                               "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                               "--no-first-run", "--disable-sync"])
        page = b.new_page()
        page.goto(f"http://127.0.0.1:{p}")
        while not tabs or next(iter(tabs.values())).state.bundle is None:
            time.sleep(0.1)
        ui = next(iter(tabs.values()))
        print(f"{'what':<44}{'size':>11}{'median ms':>11}")
        for w, h in ((640, 480), (2208, 1242)):
            fr = ui.state.frame
            left = np.array(__import__("cv2").resize(fr.left, (w, h)))
            right = np.array(__import__("cv2").resize(fr.right, (w, h)))
            st = ClientState(frame=FrameInput(left, right, Camera.preset("rc_visard", w, h)))
            st.bundle = ctx.service.predict(left, right, st.frame.camera)
            s2 = ui.settings()
            # the bundle memoises instances: clear it so each run pays for one full computation
            t = median_ms(lambda st=st, s2=s2: (st.bundle._cache.clear(), refresh(ui.client, st, s2), ui.client.flush()))
            print(f"{'app: prediction -> images pushed (2D)':<44}{f'{w}x{h}':>11}{t:>11.1f}")
            s3 = ui.settings()
            s3.mode = "3D"
            t = median_ms(lambda st=st, s3=s3: (st.bundle._cache.clear(), refresh(ui.client, st, s3), ui.client.flush()))
            print(f"{'app: prediction -> images + cloud (3D)':<44}{f'{w}x{h}':>11}{t:>11.1f}")
            # annotator: one committed brush edit = paint + atomic save + overlay JPEG push
            tmp = Path(tempfile.mkdtemp())
            try:
                from annotator import tools
                from app.annotate_panel import AnnotateState, AnnotateUI
                from app.image_plane import ImagePlane

                sess = FrameSession(tmp, "00", (h, w), who="bench")
                inst = sess.doc.add_instance("x")
                ann = AnnotateUI.__new__(AnnotateUI)
                ann.client, ann.ctx, ann.s = ui.client, ctx, AnnotateState(session=sess, left=left, right=right,
                                                                      plane=ImagePlane((0.0, 0.0), 1.0, (h, w)))
                ann.opacity, ann.tool, ann.size, ann.status = ui.opacity, ui.map_kind, ui.opacity, ui.metrics
                ann._image = ann._image_plane = None  # the first commit adds the image node, later ones its texture
                k = [0]

                def edit(ann=ann, inst=inst, h=h, w=w, k=k, sess=sess):
                    k[0] += 1
                    y = 20 + (k[0] * 7) % (h - 40)
                    region = tools.stroke_region((h, w), [(20, y), (w - 20, y)], 5)
                    ann.commit(sess.doc.paint(inst.id, region), "brush")
                    ui.client.flush()

                t = median_ms(edit)
                sess.close()
                print(f"{'annotator: brush edit -> saved + overlay':<44}{f'{w}x{h}':>11}{t:>11.1f}")
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        b.close()
    server.stop()


if __name__ == "__main__":
    main()
