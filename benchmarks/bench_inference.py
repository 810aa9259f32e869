"""Inference speed and memory of the paper and lite presets at 480x640 on this CPU, one table.

    python benchmarks/bench_inference.py [--runs 5] [--paper-weights PATH] [--lite-weights PATH]

Each configuration runs in its own worker process (peak RSS from its own VmHWM); the workers are
interleaved, one call each per round, so every ratio comes from the same minutes of the machine. A
call is what a user runs: set_stereo_pair + predict (post-processing included) for our presets, the
released forward + its argmax for "published", one SGBM for the baseline. A large fp32 (and bf16)
matmul is timed in the same run so figures can be compared across machines. The paper preset
uses the parity weights (../shared/reference/parity/make_weights.py) when present, else random.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

CONFIGS = {
    "published (paper fp32)": {"preset": "paper", "mode": "published"},
    # the same, with the allocator setting our Predictor makes (instr/model/memory.py): how much of a
    # ratio is that setting rather than our arithmetic
    "published, our allocator setting": {"preset": "paper", "mode": "published", "keep_memory": True},
    # the default paper fp32 path: parity-tested against the published outputs (tests/test_parity.py)
    "paper fp32 (exact)": {"preset": "paper", "mode": "predictor", "precision": "fp32"},
    # BatchNorm folded (instr/model/fusion.py): the same function up to rounding, which the chaotic
    # parity weights amplify past the parity tolerance, so it is not the default
    "paper fp32 (BN folded)": {"preset": "paper", "mode": "predictor", "precision": "fp32", "fuse": True},
    "paper bf16": {"preset": "paper", "mode": "predictor", "precision": "bf16", "corr": "shift"},
    # lite as shipped: what its config reads (the layer mean at 240x320, averaged with the layer
    # means at the weights' extra_sizes and, when its config says mirror_read, of the mirrored pair:
    # instr/read/layer_ensemble.py, instr/read/mirror.py; the disparity refined photometrically when it says
    # photometric_refine: instr/read/photometric.py, and the masks by the refiner the file carries:
    # instr/read/mask_refiner.py); then without the mask refiner, without either refinement, the three inputs
    # without the mirrored pass, one network input only, the last layer only, and the fast input it
    # was trained at (all of these unrefined)
    "lite fp32": {"preset": "lite", "mode": "predictor", "precision": "fp32"},
    "lite bf16": {"preset": "lite", "mode": "predictor", "precision": "bf16"},
    "lite fp32, masks not refined": {"preset": "lite", "mode": "predictor", "precision": "fp32", "refine_masks": False},
    "lite fp32, not refined": {"preset": "lite", "mode": "predictor", "precision": "fp32", "refine": False},
    "lite fp32, 3 inputs, not mirrored": {"preset": "lite", "mode": "predictor", "precision": "fp32", "mirror": False,
                                          "refine": False},
    # the refinements kept, the extra inputs (and the mirrored pass) dropped: where the score is
    "lite fp32, 240x320 + mirrored, refined": {"preset": "lite", "mode": "predictor", "precision": "fp32",
                                               "extra": []},
    "lite fp32, 240x320 only, refined": {"preset": "lite", "mode": "predictor", "precision": "fp32", "extra": [],
                                         "mirror": False},
    "lite fp32, 240x320 only": {"preset": "lite", "mode": "predictor", "precision": "fp32", "extra": [],
                                "mirror": False, "refine": False},
    "lite fp32, 240x320, last layer only": {"preset": "lite", "mode": "predictor", "precision": "fp32",
                                            "extra": [], "mirror": False, "layer": -1, "refine": False},
    "lite fp32 192x256 only (fast)": {"preset": "lite", "mode": "predictor", "precision": "fp32",
                                      "size": (192, 256), "extra": [], "mirror": False, "refine": False},
    # the fast preset (instr/model/presets.py: lite cut down to run in about SGBM's time; trained once and not
    # shipped, model card, "Training"): the last decoder layer at 128x160, with and without
    # edge snapping; lite's kept tensors stand in for its weights (the speed does not depend on them)
    "fast fp32 (not shipped)": {"preset": "fast", "mode": "predictor", "precision": "fp32", "layer": -1},
    "fast fp32, not snapped (not shipped)": {"preset": "fast", "mode": "predictor", "precision": "fp32",
                                             "layer": -1, "snap": False},
    "OpenCV SGBM 3-way": {"mode": "sgbm"},
}


def scene(seed: int = 3):
    from instr.camera import Camera
    from instr.synth.generate import render_frame

    fr = render_frame(seed, Camera.preset("rc_visard", 640, 480))
    return fr.left, fr.right


def paper_model(paper_weights: str | None, corr: str | None = None):
    """The paper preset as built and loaded, nothing rewritten (eval mode): ``paper_weights``, else
    the parity weights when present, else random (speed does not depend on the values)."""
    from instr.model.presets import build_model
    from instr.weights import load_model

    model = build_model("paper", corr)
    if paper_weights:
        model, _, _ = load_model(paper_weights, corr)
    else:
        parity = ROOT.parent / "shared" / "reference" / "parity"
        if (parity / "make_weights.py").is_file():
            sys.path.insert(0, str(parity))
            from make_weights import make_state_dict

            model.load_state_dict(make_state_dict(0), strict=True)
    return model.eval()


def make_predictor(cfg: dict, paper_weights: str | None, lite_weights: str | None, precision: str):
    import torch

    from instr.model.presets import build_model, get_config
    from instr.predictor import Predictor
    from instr.weights import load_model_and_refiner

    refiner = None
    if cfg["preset"] == "paper":
        model = paper_model(paper_weights, cfg.get("corr"))
        config = {**get_config("paper"), "preset": "paper"}
    elif cfg["preset"] == "fast":  # the lite weights' kept tensors (the speed does not depend on them)
        from instr.train.loop import init_weights

        model, config = build_model("fast"), {**get_config("fast"), "preset": "fast"}
        with contextlib.redirect_stdout(sys.stderr):  # a worker's stdout carries its timings
            init_weights(model, "lite")
        model.eval()
    else:
        torch.manual_seed(0)
        model, config = build_model("lite"), {**get_config("lite"), "preset": "lite"}
        path = lite_weights or ROOT / "assets" / "instr_lite.pt"
        if lite_weights != "none" and Path(path).is_file():  # "none": the current preset, random weights
            model, config, _, refiner = load_model_and_refiner(path)
    return Predictor(model, config, precision=precision, fuse=cfg.get("fuse"), input_size=cfg.get("size"),
                     layer=cfg.get("layer"), extra_sizes=cfg.get("extra"), mirror=cfg.get("mirror"),
                     refine=cfg.get("refine"), mask_refiner=None if cfg.get("refine_masks") is False else refiner,
                     snap_edges=cfg.get("snap", True))


def vm_hwm_mb() -> float:
    """Peak resident memory of this process (VmHWM): ru_maxrss would carry the parent's peak through
    fork + exec."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def make_call(name: str, paper_weights: str | None, lite_weights: str | None):
    """(call, precision): one call is what a user runs for one stereo pair, post-processing included."""
    import torch

    cfg = CONFIGS[name]
    left, right = scene()
    if cfg["mode"] == "sgbm":
        from instr.eval.sgbm import sgbm_disparity

        return (lambda: sgbm_disparity(left, right)), "-"
    from instr.camera import Camera

    cam = Camera.preset("rc_visard", 640, 480)
    if cfg["mode"] == "published":
        from published_equivalent import published_forward

        from instr.model.preprocess import preprocess

        # a plain model: a Predictor's would carry our inference rewrites and allocator setting
        model = paper_model(paper_weights)
        if cfg.get("keep_memory"):
            from instr.model.memory import keep_freed_memory

            keep_freed_memory()
        model.adapt_to_intrinsics(cam.focal_640, cam.baseline)

        def call():  # published_forward runs under no_grad, as the released code does: our modules'
            # inference-mode savings (the axial attention without its concatenations) stay off
            with torch.no_grad():
                out = published_forward(model, preprocess(left, (480, 640)), preprocess(right, (480, 640)))
                probs = torch.sigmoid(out["predictions_0"][0])
                probs[probs < 0.5] = 0
                probs.argmax(0)
        return call, "fp32"
    from instr.model.precision import resolve_precision

    precision = resolve_precision(cfg["precision"])
    p = make_predictor(cfg, paper_weights, lite_weights, precision)

    def call():
        p.set_stereo_pair(left, right, cam)
        p.predict()
    return call, precision


def child(name: str, paper_weights: str | None, lite_weights: str | None) -> None:
    """A worker: loads its configuration once, then times one call per "run" line on stdin, so the
    parent can interleave the configurations (every ratio from the same minutes of the machine)."""
    call, precision = make_call(name, paper_weights, lite_weights)
    call()  # warm-up (allocations, oneDNN kernels)
    print(json.dumps({"ready": name, "precision": precision}), flush=True)
    for line in sys.stdin:
        if line.strip() != "run":
            break
        t0 = time.perf_counter()
        call()
        print(json.dumps({"ms": 1000 * (time.perf_counter() - t0), "peak_rss_mb": vm_hwm_mb()}), flush=True)


def agreement(preset: str, paper_weights: str | None, lite_weights: str | None, seeds=(11, 12, 13)) -> float:
    """lite: fraction of pixels whose instance id (after matching ids) agrees between fp32 and bf16.
    paper: Pearson correlation of the last layer's mask logits, fp32 (exact) against bf16: its
    random parity weights are chaotic, so instance agreement on them would say nothing."""
    from scipy.optimize import linear_sum_assignment

    from instr.camera import Camera

    p32 = make_predictor({"preset": preset}, paper_weights, lite_weights, "fp32")
    p16 = make_predictor({"preset": preset, "corr": "shift"}, paper_weights, lite_weights, "bf16")
    agree = []
    for s in seeds:
        left, right = scene(s)
        cam = Camera.preset("rc_visard", 640, 480)
        p32.set_stereo_pair(left, right, cam)
        p16.set_stereo_pair(left, right, cam)
        if preset == "paper":
            agree.append(float(np.corrcoef(p32.logits().ravel(), p16.logits().ravel())[0, 1]))
            continue
        a, b = p32.predict().instances, p16.predict().instances
        na, nb = int(a.max()) + 1, int(b.max()) + 1
        conf = np.zeros((na, nb))
        np.add.at(conf, (a.ravel(), b.ravel()), 1)
        r, c = linear_sum_assignment(-conf)
        agree.append(conf[r, c].sum() / a.size)
    return float(np.mean(agree))


def matmul_gflops(dtype_name: str, n: int = 2048, reps: int = 10) -> float:
    import torch

    dtype = {"fp32": torch.float32, "bf16": torch.bfloat16}[dtype_name]
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2 * n**3 / float(np.median(times)) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--paper-weights")
    ap.add_argument("--lite-weights")
    ap.add_argument("--only", nargs="*", help="subset of configuration names")
    ap.add_argument("--child")
    ap.add_argument("--agreement")
    ap.add_argument("--json")
    ap.add_argument("--markdown", metavar="FILE", help="also write the table as Markdown, with the machine and date")
    args = ap.parse_args()
    if args.child:
        child(args.child, args.paper_weights, args.lite_weights)
        return
    if args.agreement:
        print(json.dumps({"agreement": agreement(args.agreement, args.paper_weights, args.lite_weights)}))
        return
    extra = [f"--paper-weights={args.paper_weights}"] if args.paper_weights else []
    extra += [f"--lite-weights={args.lite_weights}"] if args.lite_weights else []
    from instr.model.precision import cpu_has_fast_bf16

    # without bf16 hardware a 2048^3 bf16 matmul takes ~40 s (a reference loop): not timed there
    mm_types = ["fp32", "bf16"] if cpu_has_fast_bf16() else ["fp32"]
    mm = {t: matmul_gflops(t) for t in mm_types}
    names = args.only or list(CONFIGS)
    workers = {}
    for name in names:  # one process per configuration, started and warmed up one at a time
        w = subprocess.Popen([sys.executable, __file__, "--child", name, *extra], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
        workers[name] = (w, json.loads(w.stdout.readline())["precision"])
    times: dict[str, list[float]] = {n: [] for n in names}
    rss: dict[str, float] = {}
    for _ in range(args.runs):  # interleaved: round k times every configuration once
        for name in names:
            w = workers[name][0]
            w.stdin.write("run\n")
            w.stdin.flush()
            rec = json.loads(w.stdout.readline())
            times[name].append(rec["ms"])
            rss[name] = rec["peak_rss_mb"]
    for w, _ in workers.values():
        w.stdin.close()
        w.wait()
    rows = [{"name": n, "median_ms": float(np.median(times[n])), "min_ms": float(np.min(times[n])),
             "peak_rss_mb": rss[n], "runs": len(times[n]), "precision": workers[n][1]} for n in names]
    mm_after = {t: matmul_gflops(t) for t in mm_types}
    agree = {}
    for preset in ("paper", "lite"):
        out = subprocess.run([sys.executable, __file__, "--agreement", preset, *extra], capture_output=True, text=True,
                             check=True)
        agree[preset] = json.loads(out.stdout.strip().splitlines()[-1])["agreement"]
    base = next((r["median_ms"] for r in rows if r["name"].startswith("published")), None)
    sgbm = next((r["median_ms"] for r in rows if "SGBM" in r["name"]), None)
    print(f"{'configuration (480x640, batch 1)':<30}{'median ms':>11}{'min ms':>9}{'peak RSS MB':>13}"
          f"{'vs published':>14}{'vs SGBM':>9}")
    for r in rows:
        vs = f"{base / r['median_ms']:.2f}x" if base else "-"
        vsg = f"{r['median_ms'] / sgbm:.2f}" if sgbm else "-"
        print(f"{r['name']:<30}{r['median_ms']:>11.1f}{r['min_ms']:>9.1f}{r['peak_rss_mb']:>13.0f}{vs:>14}{vsg:>9}")
    print("matmul 2048^3 GFLOP/s: " + ", ".join(f"{t} {mm[t]:.0f} -> {mm_after[t]:.0f}" for t in mm_types)
          + " (before -> after the table)" + ("" if "bf16" in mm else "; no bf16 hardware: bf16 rows run fp32"))
    print(f"bf16 vs fp32 on rendered scenes: paper logits correlation {agree['paper']:.4f}, "
          f"lite instance agreement {100 * agree['lite']:.2f}%")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "matmul": [mm, mm_after], "agreement": agree}, indent=1))
    if args.markdown:
        Path(args.markdown).write_text(markdown_table(rows, base, sgbm, mm, mm_after, agree, args.runs))


def machine() -> str:
    """'AMD EPYC ..., 2 cores, AVX2 (no AVX-512)': what the figures were measured on."""
    model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                  if line.startswith("model name")), "unknown CPU") if Path("/proc/cpuinfo").is_file() else "unknown CPU"
    flags = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").is_file() else ""
    isa = "AVX2 (no AVX-512)" if "avx2" in flags else "no AVX2"
    if "avx512f" in flags:
        isa = "AVX-512 with BF16" if ("avx512_bf16" in flags or "amx_bf16" in flags) else "AVX-512, no BF16"
    import os

    return f"{model}, {os.cpu_count()} cores, {isa}"


def markdown_table(rows: list[dict], base: float | None, sgbm: float | None, mm: dict, mm_after: dict,
                   agree: dict, runs: int) -> str:
    """The printed table as Markdown, headed by the machine and the date of this one run."""
    import datetime

    lines = [f"Measured on {machine()}, {datetime.date.today().isoformat()}: one run, {runs} interleaved rounds, "
             "batch 1, 480x640, 2 threads.", "",
             "| configuration | median ms | min ms | peak RSS MB | vs published | x SGBM's time |",
             "|---|---:|---:|---:|---:|---:|"]
    for r in rows:  # the paper rows against the published code, the lite rows against SGBM
        paper = r["name"].startswith(("published", "paper"))
        vs = f"{base / r['median_ms']:.2f}x" if base and paper else ""
        vsg = f"{r['median_ms'] / sgbm:.2f}" if sgbm and not paper else ""
        lines.append(f"| {r['name']} | {r['median_ms']:.1f} | {r['min_ms']:.1f} | {r['peak_rss_mb']:.0f} | {vs} | {vsg} |")
    lines += ["", "matmul 2048^3 GFLOP/s before -> after the table: "
              + ", ".join(f"{t} {mm[t]:.0f} -> {mm_after[t]:.0f}" for t in mm),
              f"bf16 against fp32 on rendered scenes: paper logits correlation {agree['paper']:.4f}, "
              f"lite instance agreement {100 * agree['lite']:.2f}%.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
