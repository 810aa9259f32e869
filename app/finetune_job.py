"""`instr finetune` on the annotator's dataset as a background process: start, progress, stop, result.

One job per dataset (the app's context holds it, every tab shows it). The run is a separate, niced
process, so labelling never waits for it; its progress is read from the run's own log. Stopping it
sends SIGINT, which checkpoints the run: starting again resumes it. GUI-free.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from instr.train.log import read_log

FOLDER = ".annotations/finetune"  # under the dataset root: the weights, the run and the process's output


@dataclass
class FinetuneJob:
    root: Path  # the dataset (STIOS layout) whose labelled frames are trained on
    weights: str  # what it starts from (the weights the app runs)
    minutes: float = 15.0
    proc: subprocess.Popen | None = None
    started: float = 0.0
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def folder(self) -> Path:
        return Path(self.root) / FOLDER

    @property
    def out(self) -> Path:
        """The fine-tuned weights, once a run has finished."""
        return self.folder / "weights.pt"

    @property
    def run_dir(self) -> Path:
        return self.folder / "weights.run"

    @property
    def output(self) -> Path:
        return self.folder / "output.txt"

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self, minutes: float) -> None:
        """Start (or resume) the run with this time budget; ValueError while one runs."""
        with self.lock:
            if self.running():
                raise ValueError("a fine-tuning run is going already: stop it first")
            self.minutes = float(minutes)
            self.folder.mkdir(parents=True, exist_ok=True)
            if self.out.is_file():  # a new run: the last one's weights are replaced when it ends
                self.out.unlink()
            cmd = [sys.executable, "-m", "instr.cli", "finetune", "--data", str(self.root), "--out", str(self.out),
                   "--weights", str(self.weights), "--minutes", f"{self.minutes:g}", "--run", str(self.run_dir),
                   "--workers", "1"]
            with self.output.open("w") as log:
                self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                             preexec_fn=lambda: os.nice(10))
            self.started = time.time()

    def stop(self) -> None:
        """SIGINT: the run checkpoints the step it is at and exits (start resumes it)."""
        with self.lock:
            if self.running():
                assert self.proc is not None
                self.proc.send_signal(signal.SIGINT)

    def progress(self) -> tuple[float, str]:
        """(fraction of the time budget spent, one line for the user)."""
        rows = read_log(self.run_dir / "log.csv") if (self.run_dir / "log.csv").is_file() else []
        budget = 60 * self.minutes
        if self.running():
            if not rows:
                return 0.0, f"starting (loading the weights and the labelled frames; {time.time() - self.started:.0f} s)"
            spent = rows[-1]["wall_s"]
            left = max(0.0, budget - spent)
            return min(1.0, spent / budget), (f"step {int(rows[-1]['step'])}, loss {rows[-1]['loss']:.2f}; "
                                              f"{spent / 60:.1f} of {self.minutes:g} min, about {left / 60:.1f} min left")
        if self.out.is_file():
            return 1.0, f"done: {int(rows[-1]['step']) if rows else 0} steps; the fine-tuned weights are ready"
        if self.proc is not None:
            return 0.0, f"stopped: {self.last_line()}"
        return 0.0, ""

    def state(self) -> str:
        """"idle", "running", "done" (weights written) or "stopped" (failed or interrupted)."""
        if self.running():
            return "running"
        if self.out.is_file():
            return "done"
        return "stopped" if self.proc is not None else "idle"

    def last_line(self) -> str:
        """The process's last line of output that is not a progress bar (its error, or its result)."""
        try:
            text = self.output.read_text(errors="replace")
        except OSError:
            return ""
        lines = [ln.strip() for ln in text.replace("\r", "\n").splitlines() if ln.strip() and "it/s" not in ln
                 and not ln.startswith("train:")]
        return lines[-1] if lines else f"exit code {self.proc.returncode if self.proc else '?'}"

    def close(self) -> None:
        """The server stops: a running job is stopped (checkpointed), not orphaned."""
        self.stop()
