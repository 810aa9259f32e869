"""An annotation document: instances with masks, labels and z-order, edited through undoable diffs.

Pure numpy; no GUI. Each edit replaces the pixels of one instance's mask inside a bounding box;
the history stores only that box before and after (bounded memory on large images). The edits of one
user action (a pre-label is an instance and its mask; "accept all" is several) are one undo step.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

MAX_ID = 255


class AnnotationError(ValueError):
    """An edit or document that cannot be applied (unknown instance, id out of range, ...)."""


@dataclass
class Instance:
    id: int  # gray value written to the gt PNG (1..255)
    label: str
    mask: np.ndarray  # (H, W) bool


@dataclass
class Edit:
    """One undoable step. kind: "mask" (pixels of one instance), "add", "delete", "order", "rename",
    or "action": the edits of one user action (``data["edits"]``, applied in order)."""

    kind: str
    tool: str
    instance: int
    box: tuple[int, int, int, int] = (0, 0, 0, 0)  # y0, y1, x0, x1
    before: np.ndarray | None = None
    after: np.ndarray | None = None
    data: dict = field(default_factory=dict)

    @property
    def pixels(self) -> int:
        if self.kind == "action":
            return sum(e.pixels for e in self.data["edits"])
        if self.before is None or self.after is None:
            return 0
        return int((self.before != self.after).sum())

    @property
    def nbytes(self) -> int:
        if self.kind == "action":
            return sum(e.nbytes for e in self.data["edits"])
        return sum(a.nbytes for a in (self.before, self.after) if a is not None)

    def describe(self) -> str:
        """What the step did, in a user's words (the status line after an undo or redo)."""
        if self.kind == "action":
            return self.data["what"]
        if self.kind == "mask":
            return f"{self.tool} on instance {self.instance} ({self.pixels} px)"
        if self.kind == "add":
            return f"add instance {self.instance} '{self.data['label']}'"
        if self.kind == "delete":
            return f"delete instance {self.instance} '{self.data['instance'].label}'"
        if self.kind == "rename":
            return f"rename instance {self.instance} '{self.data['old']}' -> '{self.data['new']}'"
        return f"move instance {self.instance} {'forward' if self.data['to'] > self.data['from'] else 'back'}"


@dataclass
class Action:
    """A user action in progress: the edits it has made so far, and how the status line names it."""

    tool: str
    what: str
    edits: list[Edit] = field(default_factory=list)


def bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    rows, cols = np.any(mask, 1), np.any(mask, 0)
    if not rows.any():
        return None
    y0, y1 = np.nonzero(rows)[0][[0, -1]]
    x0, x1 = np.nonzero(cols)[0][[0, -1]]
    return int(y0), int(y1) + 1, int(x0), int(x1) + 1


class Document:
    """Instances in z-order (last = front, owns overlapping pixels), with undo/redo."""

    def __init__(self, shape: tuple[int, int], history_limit: int = 200):
        self.shape = tuple(shape)
        self.instances: list[Instance] = []
        self.undo_stack: list[Edit] = []
        self.redo_stack: list[Edit] = []
        self.history_limit = max(50, history_limit)
        self.revision = 0  # bumps on every change; saved files carry it
        self._action: Action | None = None  # the user action in progress (``action``)

    # ---------------------------------------------------------------- lookup
    def get(self, iid: int) -> Instance:
        for inst in self.instances:
            if inst.id == iid:
                return inst
        raise AnnotationError(f"no instance with id {iid}")

    def next_id(self) -> int:
        used = {i.id for i in self.instances}
        for i in range(1, MAX_ID + 1):
            if i not in used:
                return i
        raise AnnotationError("all 255 instance ids are in use")

    # --------------------------------------------------------------- editing
    @contextmanager
    def action(self, tool: str, what: str) -> Iterator[Action]:
        """The edits made inside are one undo step, described as ``what`` (the caller may set
        ``.what`` once it knows more). Nested actions join the outer one. Edits made before an error
        stay one step too, so nothing applied is left out of the history."""
        if self._action is not None:
            yield self._action
            return
        self._action = act = Action(tool, what)
        try:
            yield act
        finally:
            self._action = None
            if len(act.edits) == 1:
                self._push(act.edits[0])
            elif act.edits:
                self._push(Edit("action", tool, act.edits[-1].instance,
                                data={"edits": act.edits, "what": act.what}))

    def _push(self, edit: Edit) -> Edit:
        if self._action is not None:
            self._action.edits.append(edit)
            self.revision += 1
            return edit
        self.undo_stack.append(edit)
        if len(self.undo_stack) > self.history_limit:
            self.undo_stack.pop(0)
        self.redo_stack.clear()
        self.revision += 1
        return edit

    def add_instance(self, label: str = "", iid: int | None = None, mask: np.ndarray | None = None) -> Instance:
        iid = self.next_id() if iid is None else int(iid)
        if not 1 <= iid <= MAX_ID:
            raise AnnotationError(f"instance ids are 1..{MAX_ID}, got {iid}")
        if any(i.id == iid for i in self.instances):
            raise AnnotationError(f"instance id {iid} already exists")
        inst = Instance(iid, label or f"object {iid}", np.zeros(self.shape, bool))
        with self.action("add", f"add instance {iid} '{inst.label}' with its mask"):
            self.instances.append(inst)
            self._push(Edit("add", "add", iid, data={"index": len(self.instances) - 1, "label": inst.label}))
            if mask is not None:
                self.set_mask(iid, mask, tool="add")
        return inst

    def delete_instance(self, iid: int) -> None:
        inst = self.get(iid)
        idx = self.instances.index(inst)
        self.instances.remove(inst)
        self._push(Edit("delete", "delete", iid, data={"index": idx, "instance": inst}))

    def rename(self, iid: int, label: str) -> None:
        inst = self.get(iid)
        old, inst.label = inst.label, label
        self._push(Edit("rename", "rename", iid, data={"old": old, "new": label}))

    def move(self, iid: int, delta: int) -> None:
        """z-order: +1 brings forward (towards the front), -1 sends back."""
        inst = self.get(iid)
        i = self.instances.index(inst)
        j = int(np.clip(i + delta, 0, len(self.instances) - 1))
        if i == j:
            return
        self.instances.insert(j, self.instances.pop(i))
        self._push(Edit("order", "order", iid, data={"from": i, "to": j}))

    def set_mask(self, iid: int, new_mask: np.ndarray, tool: str = "mask") -> Edit | None:
        """Replace one instance's mask; only the changed box is kept for undo."""
        inst = self.get(iid)
        new_mask = np.asarray(new_mask, bool)
        changed = new_mask != inst.mask
        box = bbox(changed)
        if box is None:
            return None
        y0, y1, x0, x1 = box
        edit = Edit("mask", tool, iid, box, inst.mask[y0:y1, x0:x1].copy(), new_mask[y0:y1, x0:x1].copy())
        inst.mask[y0:y1, x0:x1] = edit.after
        return self._push(edit)

    def paint(self, iid: int, region: np.ndarray, erase: bool = False, tool: str = "brush") -> Edit | None:
        """Add (or remove) a region to an instance's mask."""
        inst = self.get(iid)
        region = np.asarray(region, bool)
        new = inst.mask & ~region if erase else inst.mask | region
        return self.set_mask(iid, new, tool)

    # ----------------------------------------------------------- undo / redo
    def _apply(self, e: Edit, undo: bool) -> None:
        if e.kind == "action":
            for sub in reversed(e.data["edits"]) if undo else e.data["edits"]:
                self._apply(sub, undo)
        elif e.kind == "mask":
            y0, y1, x0, x1 = e.box
            self.get(e.instance).mask[y0:y1, x0:x1] = e.before if undo else e.after
        elif e.kind == "add":
            if undo:
                self.instances.remove(self.get(e.instance))
            else:
                self.instances.insert(e.data["index"], Instance(e.instance, e.data["label"], np.zeros(self.shape, bool)))
        elif e.kind == "delete":
            if undo:
                self.instances.insert(e.data["index"], e.data["instance"])
            else:
                self.instances.remove(self.get(e.instance))
        elif e.kind == "rename":
            self.get(e.instance).label = e.data["old"] if undo else e.data["new"]
        elif e.kind == "order":
            a, b = (e.data["to"], e.data["from"]) if undo else (e.data["from"], e.data["to"])
            self.instances.insert(b, self.instances.pop(a))

    def _step(self, source: list[Edit], target: list[Edit], undo: bool) -> Edit | None:
        if not source:
            return None
        e = source.pop()
        self._apply(e, undo=undo)
        target.append(e)
        self.revision += 1
        return e

    def undo(self) -> Edit | None:
        return self._step(self.undo_stack, self.redo_stack, undo=True)

    def redo(self) -> Edit | None:
        return self._step(self.redo_stack, self.undo_stack, undo=False)

    def history_bytes(self) -> int:
        return sum(e.nbytes for e in self.undo_stack + self.redo_stack)

    # -------------------------------------------------------------- flatten
    def flatten(self) -> np.ndarray:
        """(H, W) uint8 label image: later (front) instances own overlapping pixels."""
        out = np.zeros(self.shape, np.uint8)
        for inst in self.instances:
            out[inst.mask] = inst.id
        return out

    def instance_at(self, row: int, col: int) -> int | None:
        """The front-most instance covering a pixel (click-to-select)."""
        for inst in reversed(self.instances):
            if inst.mask[row, col]:
                return inst.id
        return None

    @classmethod
    def from_label_image(cls, labels: np.ndarray, names: dict[int, str] | None = None) -> Document:
        doc = cls(labels.shape)
        for iid in [int(i) for i in np.unique(labels) if i > 0]:
            doc.instances.append(Instance(iid, (names or {}).get(iid, f"object {iid}"), labels == iid))
        return doc
