"""One frame being annotated: load/resume, commit edits with an immediate atomic save, frame locks.

Saving order on every commit: the full state (.annotations/NN.npz) first, then the STIOS gt PNG,
so a kill at any moment leaves at least the previous committed state readable.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path

import numpy as np

from instr.stios import atomic_write_bytes

from .document import Document, Edit
from .formats import frame_paths, load_state, read_labels, read_stios, save_state, write_labels, write_stios

LOCK_STALE_S = 30.0  # a lock not refreshed for this long belongs to a closed or killed tab


class FrameLockedError(RuntimeError):
    """Another tab holds this frame."""


class FrameLock:
    """A lock file naming its owner and refreshed while held; stale locks are taken over."""

    def __init__(self, path: Path, owner: str):
        self.path, self.owner = path, owner

    def _read(self) -> dict | None:
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return None

    def acquire(self) -> None:
        cur = self._read()
        if cur and cur.get("owner") != self.owner and time.time() - cur.get("time", 0) < LOCK_STALE_S:
            raise FrameLockedError(f"frame is open for editing in another tab ({cur.get('who', 'unknown')})")
        self.refresh()

    def check(self) -> None:
        """Before writing: refuse if another tab has taken the frame over (our lock went stale)."""
        cur = self._read()
        if cur and cur.get("owner") != self.owner and time.time() - cur.get("time", 0) < LOCK_STALE_S:
            raise FrameLockedError("another tab took this frame over; reopen it to continue")

    def refresh(self) -> None:
        atomic_write_bytes(self.path, json.dumps({"owner": self.owner, "time": time.time(),
                                                  "who": f"pid {os.getpid()}"}).encode())

    def release(self) -> None:
        cur = self._read()
        if cur and cur.get("owner") == self.owner:
            self.path.unlink(missing_ok=True)


class FrameSession:
    """Resumes from the saved state, else existing gt, else an empty document."""

    def __init__(self, surface_dir: Path, name: str, shape: tuple[int, int], owner: str | None = None,
                 scheme: str = "ycb"):
        self.paths = frame_paths(Path(surface_dir), name)
        self.name = name
        self.owner = owner or uuid.uuid4().hex
        self.lock = FrameLock(self.paths["lock"], self.owner)
        self.lock.acquire()
        self.labels = read_labels(self.paths["labels"])
        self.scheme = scheme
        if self.paths["state"].is_file():
            self.doc = load_state(self.paths["state"])
        elif self.paths["gt"].is_file():
            self.doc = read_stios(self.paths["gt"], self.labels or None)
        else:
            self.doc = Document(shape)
        if self.doc.shape != tuple(shape):
            raise ValueError(f"saved labels are {self.doc.shape[1]}x{self.doc.shape[0]} but the image is "
                             f"{shape[1]}x{shape[0]}")
        self.saved_revision = self.doc.revision

    def commit(self, edit: Edit | None = None) -> Edit | None:
        """Persist now (called after every committed edit, undo and redo)."""
        self.lock.check()
        save_state(self.paths["state"], self.doc)
        write_stios(self.paths["gt"], self.doc)
        labels = {i.id: i.label for i in self.doc.instances}
        if labels != {k: v for k, v in self.labels.items() if k in labels} or self.scheme == "custom":
            self.labels.update(labels)
            write_labels(self.paths["labels"], self.labels, self.scheme)
        self.saved_revision = self.doc.revision
        self.lock.refresh()
        return edit

    def close(self) -> None:
        self.lock.release()

    def flat(self) -> np.ndarray:
        return self.doc.flatten()
