"""Size of the app's session recording (.rrd): browse every demo frame once, then again (a user going
back and forth), as the app logs each prediction. Prints MB per newly seen frame and per revisit.

    python benchmarks/bench_recording.py [--weights lite] [--rounds 2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.inference import ModelService  # noqa: E402
from app.main import DEMO  # noqa: E402
from app.recording import Recorder  # noqa: E402
from app.state import ClientState, FrameInput  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    service = ModelService(Predictor.load(args.weights))
    ds = StiosDataset(DEMO)
    frames = [ds.load(ref) for ref in ds.frames]
    bundles = [service.predict(f.left, f.right, f.camera) for f in frames]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "session.rrd"
        rec = Recorder(path)
        for _ in range(args.rounds):
            for f, b in zip(frames, bundles):
                state = ClientState(frame=FrameInput(f.left, f.right, f.camera, f.gt, f.depth), bundle=b)
                rec.log_bundle(state)
                rec.log_bundle(state)  # the same prediction again (e.g. re-run with the same camera)
        rec.close(timeout=300)
        mb = path.stat().st_size / 1e6
    n = args.rounds * len(frames)
    print(f"{'session recording':<40}{'predictions':>12}{'logged':>8}{'MB':>9}{'MB/logged':>11}")
    print(f"{'demo frames, each predicted twice':<40}{2 * n:>12}{rec.frame:>8}{mb:>9.2f}{mb / rec.frame:>11.2f}")


if __name__ == "__main__":
    main()
