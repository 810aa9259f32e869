"""Annotation file formats: STIOS gt PNG, labels.json, COCO instance JSON (RLE), resumable state.

Every write is atomic (temporary file, flush + fsync, rename), so a crash never leaves a torn file.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from instr.stios import YCB_OBJECTS, atomic_write_bytes, read_gt, write_gt

from .document import Document, Instance

STATE_DIR = ".annotations"


class FormatError(ValueError):
    """A label file that cannot be read back."""


def ycb_labels() -> dict[int, str]:
    return {i + 1: n for i, n in enumerate(YCB_OBJECTS)}


def frame_paths(surface_dir: Path, name: str) -> dict[str, Path]:
    return {"gt": surface_dir / "gt" / f"{name}.png", "state": surface_dir / STATE_DIR / f"{name}.npz",
            "labels": surface_dir / "labels" / f"{name}.json", "legacy_labels": surface_dir / "labels.json",
            "lock": surface_dir / STATE_DIR / f"{name}.lock"}


# ------------------------------------------------------------------------------ labels.json
def read_labels(path: Path) -> dict[int, str]:
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
        return {int(k): str(v) for k, v in data.get("labels", {}).items()}
    except (ValueError, AttributeError) as exc:
        raise FormatError(f"cannot read {path}: {exc}") from None


def write_labels(path: Path, labels: dict[int, str], scheme: str = "custom") -> None:
    payload = {"scheme": scheme, "labels": {str(k): v for k, v in sorted(labels.items())}}
    atomic_write_bytes(path, json.dumps(payload, indent=1).encode())


# ------------------------------------------------------------------------------- STIOS gt
def write_stios(path: Path, doc: Document) -> None:
    write_gt(path, doc.flatten())


def read_stios(path: Path, names: dict[int, str] | None = None) -> Document:
    return Document.from_label_image(read_gt(path), names)


# ------------------------------------------------------------------- resumable full state
def save_state(path: Path, doc: Document) -> None:
    """Instances (ids, labels, z-order) with their own, possibly overlapping, masks."""
    buf = io.BytesIO()
    masks = np.stack([i.mask for i in doc.instances]) if doc.instances else np.zeros((0, *doc.shape), bool)
    meta = {"ids": [i.id for i in doc.instances], "labels": [i.label for i in doc.instances],
            "shape": list(doc.shape), "revision": doc.revision}
    np.savez_compressed(buf, masks=np.packbits(masks, axis=-1), meta=np.array(json.dumps(meta)))
    atomic_write_bytes(path, buf.getvalue())


def load_state(path: Path) -> Document:
    try:
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            shape = tuple(meta["shape"])
            masks = np.unpackbits(z["masks"], axis=-1, count=shape[1]).astype(bool)
    except (OSError, ValueError, KeyError) as exc:
        raise FormatError(f"cannot read annotation state {path}: {exc}") from None
    doc = Document(shape)
    doc.instances = [Instance(i, lab, m) for i, lab, m in zip(meta["ids"], meta["labels"], masks)]
    doc.revision = int(meta.get("revision", 0))
    return doc


# ---------------------------------------------------------------------------------- COCO
def to_coco(doc: Document, file_name: str, image_id: int = 1) -> dict:
    """COCO instance annotations with RLE masks (pycocotools) of the flattened, exclusive masks."""
    from pycocotools import mask as mask_utils

    flat = doc.flatten()
    anns, cats = [], {}
    for k, inst in enumerate(doc.instances):
        m = np.asfortranarray((flat == inst.id).astype(np.uint8))
        if not m.any():
            continue
        rle = mask_utils.encode(m)
        cats.setdefault(inst.label, len(cats) + 1)
        anns.append({"id": k + 1, "image_id": image_id, "category_id": cats[inst.label], "instance_id": inst.id,
                     "segmentation": {"size": rle["size"], "counts": rle["counts"].decode()},
                     "area": float(mask_utils.area(rle)), "bbox": [float(v) for v in mask_utils.toBbox(rle)],
                     "iscrowd": 0})
    return {"images": [{"id": image_id, "file_name": file_name, "height": doc.shape[0], "width": doc.shape[1]}],
            "annotations": anns, "categories": [{"id": v, "name": k} for k, v in cats.items()]}


def from_coco(data: dict, image_id: int = 1) -> Document:
    from pycocotools import mask as mask_utils

    img = next((i for i in data["images"] if i["id"] == image_id), None)
    if img is None:
        raise FormatError(f"no image {image_id} in COCO file")
    names = {c["id"]: c["name"] for c in data.get("categories", [])}
    doc = Document((img["height"], img["width"]))
    for a in data["annotations"]:
        if a["image_id"] != image_id:
            continue
        seg = a["segmentation"]
        rle = {"size": seg["size"], "counts": seg["counts"].encode() if isinstance(seg["counts"], str) else seg["counts"]}
        doc.instances.append(Instance(int(a.get("instance_id", a["id"])), names.get(a["category_id"], "object"),
                                      mask_utils.decode(rle).astype(bool)))
    return doc


def write_coco(path: Path, doc: Document, file_name: str) -> None:
    atomic_write_bytes(path, json.dumps(to_coco(doc, file_name)).encode())
