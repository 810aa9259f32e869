"""INSTR: unknown object segmentation from stereo images (Durner, Boerdijk et al., IROS 2021)."""

from instr.camera import Camera, CameraError
from instr.checkpoint import CheckpointError
from instr.image_io import ImageError, read_image
from instr.model.network import INSTR
from instr.model.presets import PRESETS, build_model
from instr.predictor import Prediction, Predictor

__all__ = ["Camera", "CameraError", "CheckpointError", "ImageError", "INSTR", "PRESETS", "Prediction",
           "Predictor", "build_model", "read_image"]
__version__ = "0.1.0"
