"""Writing a prediction to disk: STIOS-style instance PNG, masks + scores, disparity, point cloud."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from instr.palette import colorize
from instr.predictor import Prediction
from instr.stios import atomic_write_bytes, encode_png


def write_ply(path: Path, points: np.ndarray, colors: np.ndarray) -> None:
    """Point cloud as binary PLY through open3d (float32 xyz, uint8 rgb)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    pcd.colors = o3d.utility.Vector3dVector(colors.astype(np.float64) / 255.0)
    tmp = path.with_name(path.name + ".tmp.ply")
    if not o3d.io.write_point_cloud(str(tmp), pcd, write_ascii=False):
        raise OSError(f"cannot write {path}")
    tmp.replace(path)


def written_from(out: Path, stem: str) -> str | None:
    """The source path a previous ``write_prediction`` into ``out`` under ``stem`` recorded ('' when
    it recorded none), or None when there is no such prediction."""
    path = out / f"{stem}_masks.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            return str(z["source"]) if "source" in z else ""
    except (OSError, ValueError):
        return ""


def write_prediction(out: Path, stem: str, pred: Prediction, points: np.ndarray, colors: np.ndarray,
                     disagreement: np.ndarray | None = None,
                     network_disparity: np.ndarray | None = None, source: str = "") -> list[Path]:
    """Files: <stem>_instances.png (uint8 ids, 0 = background), <stem>_masks.npz (masks, scores,
    query_ids), <stem>_disparity.npy / .png, <stem>_depth.npy, <stem>_points.ply, with the
    mirrored pass <stem>_disagreement.npy (px, NaN where one view alone sees the pixel), and with
    the photometric refinement <stem>_network_disparity.npy (px, the network's before it). source:
    the left image's path, kept in the masks file (a later prediction of another image with the
    same name can tell the files are not its own)."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "instances": out / f"{stem}_instances.png",
        "masks": out / f"{stem}_masks.npz",
        "disparity": out / f"{stem}_disparity.npy",
        "disparity_png": out / f"{stem}_disparity.png",
        "depth": out / f"{stem}_depth.npy",
        "points": out / f"{stem}_points.ply",
    }
    atomic_write_bytes(paths["instances"], encode_png(pred.instances))
    np.savez_compressed(paths["masks"], masks=pred.masks, scores=pred.scores, query_ids=pred.query_ids,
                        source=np.array(source))
    np.save(paths["disparity"], pred.disparity)
    np.save(paths["depth"], pred.depth)
    atomic_write_bytes(paths["disparity_png"], encode_png(colorize(pred.disparity)))
    write_ply(paths["points"], points, colors)
    if disagreement is not None:
        paths["disagreement"] = out / f"{stem}_disagreement.npy"
        np.save(paths["disagreement"], disagreement)
    if network_disparity is not None:
        paths["network_disparity"] = out / f"{stem}_network_disparity.npy"
        np.save(paths["network_disparity"], network_disparity)
    return list(paths.values())
