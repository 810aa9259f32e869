"""Ctrl-C and SIGTERM with tabs open: exit status 0, no traceback, the session recording closed with
its footer, every frame lock released."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time

import pytest

from annotator.session import FrameSession
from app.main import DEMO

from .test_app import ARGS, CHROMIUM, free_port, wait_for


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("mode", ["app", "annotate"])
def test_signal_with_tabs_open_exits_cleanly(tmp_path, lite_checkpoint, sig, mode):
    if not CHROMIUM.exists():
        pytest.skip("Debian chromium not installed")
    import rerun as rr
    from playwright.sync_api import sync_playwright

    root = tmp_path / "labels"
    shutil.copytree(DEMO / "rc_visard", root / "rc_visard")
    port = free_port()
    cmd = [sys.executable, "-m", "app.main", "--port", str(port), "--weights", str(lite_checkpoint),
           "--sessions", str(tmp_path / "sessions")] + (["--annotate", str(root)] if mode == "annotate" else [])
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_for(lambda: "INSTR app on" in (proc.stdout.readline() or ""), timeout=120, what="server start")
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            pages = [b.new_page() for _ in range(2)]
            for pg in pages:
                pg.goto(f"http://127.0.0.1:{port}")
            time.sleep(6.0)  # both tabs open their frame (and the annotator takes its lock)
            proc.send_signal(sig)
            out, _ = proc.communicate(timeout=60)
            b.close()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "Traceback" not in out and "Error" not in out, out
    rrds = list((tmp_path / "sessions").glob("*.rrd"))
    assert len(rrds) == 1
    rr.chunk.RrdReader(str(rrds[0])).store()  # raises "Legacy RRD without footer" for an unclosed file
    if mode == "annotate":
        t0 = time.time()
        FrameSession(root / "rc_visard" / "demo", "00", (480, 640)).close()  # the lock is free at once
        assert time.time() - t0 < 1.0
