"""INSTR: unknown object segmentation from stereo images (Durner, Boerdijk et al., IROS 2021)."""

from .camera import Camera, CameraError
from .checkpoint import CheckpointError
from .image_io import ImageError, read_image
from .model import INSTR
from .predictor import Prediction, Predictor
from .presets import PRESETS, build_model

__all__ = ["Camera", "CameraError", "CheckpointError", "ImageError", "INSTR", "PRESETS", "Prediction",
           "Predictor", "build_model", "read_image"]
__version__ = "0.1.0"
