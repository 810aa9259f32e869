"""One frame being annotated: load/resume, commit edits with an immediate atomic save, frame locks.

Saving order on every commit: the full state (.annotations/NN.npz) first, then the STIOS gt PNG,
so a kill at any moment leaves at least the previous committed state readable.
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path

import numpy as np

from .document import Document, Edit
from .formats import frame_paths, load_state, read_labels, read_stios, save_state, write_labels, write_stios


class FrameLockedError(RuntimeError):
    """Another tab or process holds this frame."""


class FrameLock:
    """An exclusive ``flock`` on the frame's lock file. The kernel drops it when the holding process
    dies (SIGKILL included), so a dead process never blocks a frame; two tabs of one server conflict
    too, since flock locks belong to an open file, not to a process. The file is never deleted
    (deleting a locked path would let two holders lock two different files)."""

    def __init__(self, path: Path, who: str = ""):
        self.path, self.who = path, who or f"pid {os.getpid()}"
        self._fd: int | None = None

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = json.loads(os.pread(fd, 4096, 0) or b"{}").get("who", "unknown")
            except ValueError:
                holder = "unknown"
            os.close(fd)
            raise FrameLockedError(f"frame is open for editing in another tab ({holder})") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps({"who": self.who}).encode(), 0)
        self._fd = fd

    def check(self) -> None:
        """Before writing: refuse unless this session still holds the frame."""
        if self._fd is None:
            raise FrameLockedError("this frame was closed here; reopen it to continue")

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def read_saved(surface_dir: Path, name: str) -> tuple[Document | None, float]:
    """The frame's saved labels without taking its lock (a read-only view of a frame another tab
    edits): the full state if there is one, else the gt PNG, else None; with that file's mtime, so a
    viewer can tell when it changed."""
    paths = frame_paths(Path(surface_dir), name)
    if paths["state"].is_file():
        return load_state(paths["state"]), paths["state"].stat().st_mtime
    if paths["gt"].is_file():
        return read_stios(paths["gt"]), paths["gt"].stat().st_mtime
    return None, 0.0


class FrameSession:
    """Resumes from the saved state, else existing gt, else an empty document."""

    def __init__(self, surface_dir: Path, name: str, shape: tuple[int, int], who: str = "", scheme: str = "ycb"):
        self.paths = frame_paths(Path(surface_dir), name)
        self.name = name
        self.lock = FrameLock(self.paths["lock"], who)
        self.lock.acquire()
        try:
            self._load(shape, scheme)
        except BaseException:
            self.lock.release()
            raise

    def _load(self, shape: tuple[int, int], scheme: str) -> None:
        # names are per frame (labels/NN.json); a surface-wide labels.json of older versions is read
        # for frames that have no file of their own
        self.labels = read_labels(self.paths["labels"]) if self.paths["labels"].is_file() else \
            read_labels(self.paths["legacy_labels"])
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
        if labels != self.labels or not self.paths["labels"].is_file():
            write_labels(self.paths["labels"], labels, self.scheme)
            self.labels = labels
        self.saved_revision = self.doc.revision
        return edit

    def close(self) -> None:
        self.lock.release()

    def flat(self) -> np.ndarray:
        return self.doc.flatten()
