"""How soon the app's answers are on screen, measured in a real browser from its pixels.

    python benchmarks/bench_app_latency.py [--runs 5] [--weights lite] [--dump DIR]

A headless Debian Chromium (1400x860) opens the app on the demo frames. For each demo frame used,
three reference screenshots are taken once the view is steady: with no masks (score threshold 1),
with the single-pass read's masks, and with the full read's. Then, with the server's prediction cache
emptied before each run (a warm server that has not seen the frame), the prefetch off:

- page load: a new page is opened and screenshotted until its masks are on screen;
- Next: the Next button is clicked and the page screenshotted until the first masks are on screen,
  then until the full read is;
- Next, prefetched: the same, with the app's prefetch on (the frame Next opens is predicted while the
  model is idle after the open frame's full read) and the prefetch finished before the click, as it is
  for a user who looks at a frame for longer than one prediction;
- 3D and Compare with: the 3-D cloud, and layer 0 beside the read shown, from the click until the
  screen shows them (``view_switch``).

The watched screenshots are clipped to the box of the pixels the tests read; a time is when the
first screenshot showing the state came back (an upper bound), and the row under it when that
screenshot began (a lower bound: the state appeared in between).
"Masks on screen": at least half of the pixels the masks change (final reference against the one
without masks, > 40 grey levels in a channel) differ from the maskless view. "Full read on screen":
98% of the pixels inside the regions where the single-pass and the full read look different (> 40;
eroded by one pixel, so panel edges and digits a pixel off do not count) are nearer the full read's
reference than the single pass's (a pixel-wise choice between the two looks). Only the image panels
are read, never the control panel (its text changes from run to run). """

from __future__ import annotations

import argparse
import socket
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.inference import ModelService  # noqa: E402
from app.main import DEMO, build_server  # noqa: E402
from app.screenshots import CHROMIUM_ARGS, control_panel_left, dismiss_notifications, wait_until  # noqa: E402
from app.state import AppContext  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402

ARGS = CHROMIUM_ARGS
VIEWPORT = {"width": 1400, "height": 860}
BEGAN = "  its screenshot had begun"  # the state appeared between this and the row above


def port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def shot(page, clip: dict | None = None) -> np.ndarray:
    buf = page.screenshot(clip=clip) if clip else page.screenshot()
    return cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_COLOR).astype(np.int16)


def steady(page, tol: float = 0.3) -> np.ndarray:
    last = shot(page)
    for _ in range(40):
        time.sleep(0.4)
        s = shot(page)
        if np.abs(s - last).mean() <= tol:
            return s
        last = s
    return last


def wait(cond, timeout: float = 120.0) -> None:
    wait_until(cond, timeout, "the app did not answer", poll=0.05)


def dismiss(page) -> None:
    dismiss_notifications(page, timeout_ms=500)


class References:
    """The three looks of one frame and the pixel tests against them."""

    def __init__(self, bare: np.ndarray, quick: np.ndarray, full: np.ndarray, panel_left: int):
        masks = np.abs(full - bare).max(-1) > 40
        differs = np.abs(full - quick).max(-1) > 40
        # the image panels only: the control panel's text (a read's time in ms) changes from run to run
        masks[:, panel_left:] = differs[:, panel_left:] = False
        # the watched screenshots cover only the pixels the tests read (the masks' box): a whole-page
        # screenshot takes 250-850 ms here, a clip of the left panel about 80 ms
        ys, xs = np.nonzero(masks | differs)
        x0, y0, x1, y1 = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1) if len(xs) else \
            (0, 0, full.shape[1], full.shape[0])
        self.clip = {"x": x0, "y": y0, "width": x1 - x0, "height": y1 - y0}
        crop = (slice(y0, y1), slice(x0, x1))
        self.bare, self.quick, self.full = bare[crop], quick[crop], full[crop]
        # the full read is told from the single pass by the inside of the regions they differ in: a
        # panel's edge or a colour bar's digits can land a pixel off between two drawings of one look
        self.masks, self.differs = masks[crop], cv2.erode(differs[crop].astype(np.uint8), np.ones((3, 3), np.uint8)) > 0

    def masks_shown(self, s: np.ndarray) -> bool:
        return bool(self.masks.any()) and float((np.abs(s - self.bare).max(-1) > 40)[self.masks].mean()) >= 0.5

    def full_shown(self, s: np.ndarray) -> bool:
        if not self.differs.any():
            return self.masks_shown(s)
        nearer = np.abs(s - self.full).max(-1) < np.abs(s - self.quick).max(-1)
        return float(nearer[self.differs].mean()) >= 0.98


def references(page, ui) -> References:
    """The open frame's three looks, ``ui`` left as it was (full read, threshold 0.5)."""
    choices = list(ui.net_size.options)
    wait(ui.settled)
    full = steady(page)
    ui.threshold.value = 1.0
    bare = steady(page)
    ui.threshold.value = 0.5
    single = next((c for c in choices if "+" not in c), None)
    quick = full
    if single is not None and single != ui.net_size.value:
        chosen = ui.net_size.value
        ui.net_size.value = single
        wait(ui.settled)
        quick = steady(page)
        ui.net_size.value = chosen
        wait(ui.settled)
        steady(page)
    panel_left = int(control_panel_left(page))
    return References(bare, quick, full, panel_left)


class ServerClock:
    """When the server had drawn a tab's first answer and its full read (polled every 5 ms on a thread):
    what the screen's times include beyond the browser's own rendering."""

    def __init__(self, t0: float, tab, frame: str):
        self.t0, self.tab, self.frame = t0, tab, frame
        self.first = self.full = float("nan")
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()

    def _poll(self) -> None:
        while time.perf_counter() - self.t0 < 20.0 and np.isnan(self.full):
            ui = self.tab()
            fr = None if ui is None else ui.state.frame
            if fr is not None and fr.key and fr.key.endswith(self.frame) and ui.state.drawn is not None:
                t = time.perf_counter() - self.t0
                if np.isnan(self.first):
                    self.first = t
                if ui.settled():
                    self.full = t
            time.sleep(0.005)

    def join(self) -> tuple[float, float]:
        self._thread.join()
        return self.first, self.full


Seen = tuple[float, float]  # (s when the screenshot began, s when it came back)


def seen_rows(name: str, seen: list[Seen]) -> list[tuple[str, list[float]]]:
    """A screen time's two table rows: when the screenshot showing it came back, and when it began."""
    return [(name, [s[1] for s in seen]), (BEGAN, [s[0] for s in seen])]


def watch(page, refs: References, t0: float, timeout: float = 20.0,
          dump: Path | None = None) -> tuple[Seen, Seen, list[float]]:
    """Screenshot until the full read is on screen: the first masks and the full read, each as (s when
    the first screenshot showing it began, s when it came back: the state appeared in between), and
    the screenshot times. dump: where a watch that never saw the full read leaves its images."""
    nan = float("nan")
    first = full = (nan, nan)
    times = []
    while time.perf_counter() - t0 < timeout:
        a = time.perf_counter()
        s = shot(page, refs.clip)
        times.append(time.perf_counter() - a)
        seen = (a - t0, time.perf_counter() - t0)
        if np.isnan(first[1]) and refs.masks_shown(s):
            first = seen
        if refs.full_shown(s):
            full = seen
            if np.isnan(first[1]):
                first = seen
            break
    else:
        if dump is not None:  # what the page showed beside what the test looked for
            dump.mkdir(parents=True, exist_ok=True)
            for name, img in (("last", s), ("full", refs.full), ("quick", refs.quick), ("bare", refs.bare)):
                cv2.imwrite(str(dump / f"{name}.png"), img.astype(np.uint8))
            cv2.imwrite(str(dump / "differs.png"), refs.differs.astype(np.uint8) * 255)
    return first, full, times


def view_switch(page, ui, runs: int, choice: str, back: str, shots: list[float]) -> list[float]:
    """Seconds from asking for a view (the 3D button, or a "Compare with" read) until the screen shows
    it: 90% of the pixels it changes (> 40 grey levels) within 30 of its steady look."""
    def ask(value: str) -> None:
        if value in ("2D", "3D"):
            page.get_by_role("button", name=value).click()
            wait(lambda: ui.settings_mode == value)
        else:
            ui.compare.dropdown.value = value

    page.get_by_text("3D" if choice in ("2D", "3D") else "Attention", exact=True).first.click()
    ask(choice)
    target = steady(page)
    ask(back)
    before = steady(page)
    changed = np.abs(target - before).max(-1) > 40
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        ask(choice)
        while time.perf_counter() - t0 < 120:
            t1 = time.perf_counter()
            s = shot(page)
            shots.append(time.perf_counter() - t1)
            if float((np.abs(s - target).max(-1) <= 30)[changed].mean()) >= 0.9:
                break
        out.append(time.perf_counter() - t0)
        ask(back)
        steady(page)
    return out


def main() -> None:
    from playwright.sync_api import sync_playwright

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="measured runs of each kind")
    ap.add_argument("--weights", default="lite", help="weights the app serves")
    ap.add_argument("--dump", type=Path, help="where a run that never saw the full read writes its screenshots")
    args = ap.parse_args()
    ctx = AppContext(ModelService(Predictor.load(args.weights), prefetch=False), {"demo": StiosDataset(DEMO)})
    p = port()
    server, tabs = build_server(ctx, "127.0.0.1", p)
    url = f"http://127.0.0.1:{p}"
    rows: list[tuple[str, list[float]]] = []
    shots: list[float] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        page = browser.new_page(viewport=VIEWPORT)
        page.goto(url)
        wait(lambda: bool(tabs))
        ui = next(iter(tabs.values()))
        wait(ui.settled)
        time.sleep(1.0)
        dismiss(page)
        frames = list(ui.frame.options)
        first_frame, next_frame = frames[0], frames[1 % len(frames)]
        refs = {first_frame: references(page, ui)}
        ui.frame.value = next_frame
        wait(lambda: ui.state.frame.key.endswith(next_frame) and ui.settled())
        refs[next_frame] = references(page, ui)

        load_first: list[Seen] = []
        server_load: list[float] = []
        for _ in range(args.runs):  # page load on a warm server, frame not cached
            ctx.service.cache.clear()
            other = browser.new_page(viewport=VIEWPORT)
            known = set(tabs)
            t0 = time.perf_counter()
            clock = ServerClock(t0, lambda known=known: next((tabs[k] for k in list(tabs) if k not in known), None),
                                first_frame)
            other.goto(url)
            first, _, times = watch(other, refs[first_frame], t0, dump=args.dump)
            load_first.append(first)
            server_load.append(clock.join()[0])
            shots += times
            other.close()
            time.sleep(1.0)
        rows += [*seen_rows("page load -> first masks", load_first), ("  the server had drawn them", server_load)]

        next_first: list[Seen] = []
        next_full: list[Seen] = []
        server_first: list[float] = []
        server_full: list[float] = []
        for _ in range(args.runs):
            ui.frame.value = first_frame
            wait(lambda: ui.state.frame.key.endswith(first_frame) and ui.settled())
            steady(page)
            ctx.service.cache.clear()
            t0 = time.perf_counter()
            clock = ServerClock(t0, lambda: ui, next_frame)
            page.get_by_role("button", name="Next").first.click()
            first, full, times = watch(page, refs[next_frame], t0, dump=args.dump)
            next_first.append(first)
            next_full.append(full)
            a, b = clock.join()
            server_first.append(a)
            server_full.append(b)
            shots += times
        rows += [*seen_rows("Next -> first masks", next_first), ("  the server had drawn them", server_first),
                 *seen_rows("Next -> full read", next_full), ("  the server had drawn it", server_full)]

        pre_full: list[Seen] = []
        server_pre: list[float] = []
        ctx.service.prefetching = True
        nxt = ctx.datasets["demo"].load(ctx.datasets["demo"].find(ui.state.frame.key))  # the frame Next opens
        for _ in range(args.runs):
            ctx.service.cache.clear()
            ui.frame.value = first_frame
            wait(lambda: ui.state.frame.key.endswith(first_frame) and ui.settled())
            wait(lambda: ctx.service.idle and ctx.service.cached(nxt.left, nxt.right, nxt.camera) is not None)
            steady(page)
            t0 = time.perf_counter()
            clock = ServerClock(t0, lambda: ui, next_frame)
            page.get_by_role("button", name="Next").first.click()
            _, full, times = watch(page, refs[next_frame], t0, dump=args.dump)
            pre_full.append(full)
            server_pre.append(clock.join()[1])
            shots += times
        ctx.service.prefetching = False
        rows += [*seen_rows("Next, prefetched -> full", pre_full), ("  the server had drawn it", server_pre)]
        rows += [("3D -> the cloud", view_switch(page, ui, args.runs, "3D", "2D", shots)),
                 ("Compare with -> layer 0", view_switch(page, ui, args.runs, "layer 0", "none", shots))]
        browser.close()
    server.stop()
    print(f"{'what':<28}{'median s':>10}{'min s':>8}{'max s':>8}  runs (demo frames {first_frame} -> {next_frame})")
    for name, vals in rows:
        v = np.array(vals, float)
        print(f"{name:<28}{np.nanmedian(v):>10.2f}{np.nanmin(v):>8.2f}{np.nanmax(v):>8.2f}  "
              + " ".join(f"{x:.2f}" for x in v))
    print(f"one screenshot: median {1000 * np.median(shots):.0f} ms; full read: {ctx.service.default_input.label}")


if __name__ == "__main__":
    main()
