"""`instr-app`: the viser web UI. With no arguments it opens the bundled demo scenes and weights."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from pathlib import Path

import viser

from annotator.click_refiner import load_refiner
from instr.checkpoint import CheckpointError
from instr.cli import (
    EXTRA_SIZES_HELP,
    INPUT_SIZE_HELP,
    MIRROR_HELP,
    PRECISION_HELP,
    REFINE_HELP,
    HelpFormatter,
    size_arg,
    sizes_arg,
)
from instr.predictor import Predictor
from instr.stios import StiosDataset, StiosError

from .inference import ModelService, NetworkInput
from .loop_events import install as install_loop_events
from .panels import TabUI
from .recording import Recorder, session_path
from .state import AppContext, ClientState, eval_key

DEMO = Path(__file__).resolve().parent.parent / "assets" / "demo"


def add_recording_controls(client: viser.ClientHandle, recorder: Recorder) -> None:
    """Session recording: on/off and "new recording"; shows the file and the viewer URL."""
    with client.gui.add_folder("Recording (rerun)", expand_by_default=False):
        on = client.gui.add_checkbox("Record session", recorder.enabled)
        new = client.gui.add_button("Start a new recording")
        info = client.gui.add_markdown("")

        def show() -> None:
            lines = [f"file: `{recorder.path}`" if recorder.path else "no file"]
            if recorder.url:
                lines.append(f"viewer: [{recorder.url}]({recorder.url})")
            if recorder.error:
                lines.append(f"**recording problem:** {recorder.error}")
            info.content = "  \n".join(lines)

        @on.on_update
        def _(_) -> None:
            recorder.enabled = on.value
            show()

        @new.on_click
        def _(_) -> None:
            recorder.new_recording()
            show()

        show()


def build_server(ctx: AppContext, host: str = "127.0.0.1", port: int = 8080) -> tuple[viser.ViserServer, dict]:
    """A server whose every new tab gets its own ClientState and panels. Returns (server, tabs)."""
    install_loop_events()  # before the server makes any client's message buffer
    server = viser.ViserServer(host=host, port=port, label="INSTR", verbose=False)
    # +y up from the start: a new client that switches its up direction after connecting turns its
    # camera with it, which would undo the 2-D view's framing
    server.scene.set_up_direction("+y")
    server.initial_camera.up = (0.0, 1.0, 0.0)
    server.initial_camera.position = (0.0, -0.9, 5.0)
    server.initial_camera.look_at = (0.0, -0.9, 0.0)
    tabs: dict[int, TabUI] = {}

    @server.on_client_connect
    def _(client: viser.ClientHandle) -> None:
        if ctx.annotate_root is not None:
            from .annotate_panel import AnnotateUI

            tabs[client.client_id] = AnnotateUI(client, ctx)
            return
        ui = TabUI(client, ctx, ClientState())
        tabs[client.client_id] = ui
        if ctx.recorder is not None:
            add_recording_controls(client, ctx.recorder)

    @server.on_client_disconnect
    def _(client: viser.ClientHandle) -> None:
        ui = tabs.pop(client.client_id, None)
        if ui is not None and hasattr(ui, "close"):
            ui.close()  # an annotator tab releases its frame lock

    return server, tabs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="instr-app", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--host", default="127.0.0.1", help="the address to serve on (loopback: this machine only)")
    ap.add_argument("--port", type=int, default=8080, help="the port to serve on (0: any free one)")
    ap.add_argument("--data", help="a STIOS-layout folder to browse beside the demo scenes")
    ap.add_argument("--weights", default="lite", help="lite (shipped) or a checkpoint path")
    ap.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "auto"], help=PRECISION_HELP)
    ap.add_argument("--input-size", type=size_arg, metavar="HxW", help=INPUT_SIZE_HELP)
    ap.add_argument("--extra-sizes", type=sizes_arg, metavar="HxW,...", help=EXTRA_SIZES_HELP)
    ap.add_argument("--mirror", action=argparse.BooleanOptionalAction, default=None, help=MIRROR_HELP)
    ap.add_argument("--refine", action=argparse.BooleanOptionalAction, default=None, help=REFINE_HELP)
    ap.add_argument("--eval-json", metavar="FILE", help="an `instr eval --json` result: frames listed worst first")
    ap.add_argument("--annotate", metavar="ROOT", help="open the annotator on a STIOS-layout folder")
    ap.add_argument("--click-refiner", metavar="FILE.pt",
                    help="the annotator's click refiner (default: the shipped one; annotator/click_training.py "
                    "trains one)")
    ap.add_argument("--no-prefetch", action="store_true",
                    help="do not predict the frames Next opens while the model is idle")
    ap.add_argument("--rerun", metavar="FILE.rrd", help="record the session to this file")
    ap.add_argument("--rerun-serve", action="store_true", help="stream to a rerun viewer on 127.0.0.1")
    ap.add_argument("--sessions", default="sessions", help="folder for the default per-session recordings")
    ap.add_argument("--no-record", action="store_true", help="do not record the session to rerun")
    args = ap.parse_args(argv)
    try:
        # BatchNorm folded for every preset: the fastest path that computes the same function (the
        # library default keeps paper fp32 bit-close to the published arithmetic for its parity test)
        predictor = Predictor.load(args.weights, precision=args.precision, fuse=True, input_size=args.input_size,
                                   extra_sizes=args.extra_sizes, mirror=args.mirror, refine=args.refine)
        datasets = {"demo": StiosDataset(DEMO)}
        if args.data:
            datasets[Path(args.data).name or "data"] = StiosDataset(args.data)
        if args.annotate:
            datasets = {Path(args.annotate).name or "annotate": StiosDataset(args.annotate)}
        click_refiner = load_refiner(args.click_refiner) if args.click_refiner else "shipped"
    except (CheckpointError, StiosError, ValueError, OSError) as exc:
        print(f"instr-app: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    ctx = AppContext(ModelService(predictor, click_refiner=click_refiner, prefetch=not args.no_prefetch), datasets,
                     annotate_root=Path(args.annotate) if args.annotate else None)
    if args.eval_json:
        try:
            res = json.loads(Path(args.eval_json).read_text())
            name = Path(args.data).name if args.data else "demo"
            main = tuple(res.get("input_size") or predictor.input_size)  # older results: the default
            network = NetworkInput((main, *(tuple(s) for s in res.get("extra_sizes", []))), bool(res.get("mirror")),
                                   bool(res.get("refine")))
            ctx.eval_results[eval_key(name, res["sensor"], network.label)] = res["per_frame"]
        except (OSError, ValueError, KeyError) as exc:
            print(f"instr-app: error: cannot read {args.eval_json}: {exc}", file=sys.stderr)
            return 2
    if not args.no_record or args.rerun or args.rerun_serve:
        path = Path(args.rerun) if args.rerun else (None if args.no_record else session_path(Path(args.sessions)))
        try:
            ctx.recorder = Recorder(path, serve=args.rerun_serve, sessions=None if args.rerun else Path(args.sessions))
            print(f"recording this session to {path}" if path else "", flush=True)
            if ctx.recorder.url:
                print(f"rerun viewer stream: {ctx.recorder.url}", flush=True)
        except Exception as exc:  # recording is optional: report, go on
            print(f"instr-app: warning: recording disabled ({exc})", file=sys.stderr)
    server, tabs = build_server(ctx, args.host, args.port)
    print(f"INSTR app on http://{args.host}:{server.get_port()}", flush=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    stop.wait()
    shutdown(server, tabs, ctx)
    return 0


def shutdown(server: viser.ViserServer, tabs: dict, ctx: AppContext) -> None:
    """Ctrl-C or SIGTERM: release every frame lock, close the recording with its footer, stop serving,
    and leave quietly. Worker threads still running (viser's, the model's) are not waited for: their
    late callbacks would only report that the server has gone."""
    for ui in list(tabs.values()):
        if hasattr(ui, "close"):
            ui.close()
    for job in list(ctx.jobs.values()):
        job.close()  # a fine-tuning run checkpoints and stops with the server
    if ctx.recorder is not None:
        ctx.recorder.close()
    ctx.service.shutdown()
    print("instr-app: stopped", flush=True)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)  # skip interpreter teardown while daemon threads may still hold callbacks


if __name__ == "__main__":
    sys.exit(main())
