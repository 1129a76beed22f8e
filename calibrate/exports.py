"""Intrinsics for other tools: OpenCV FileStorage YAML and ROS ``camera_info`` YAML."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from calibrate.intrinsics_file import Intrinsics
from drivers.files import write_text

__all__ = ["opencv_yaml", "ros_camera_info_yaml", "write_opencv_yaml", "write_ros_yaml"]


def opencv_yaml(intr: Intrinsics) -> str:
    """The keys OpenCV's calibration sample writes: image_width, image_height, camera_matrix,
    distortion_coefficients (readable with ``cv2.FileStorage``)."""
    fs = cv2.FileStorage("intrinsics.yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("camera_name", intr.camera)
    fs.write("image_width", int(intr.image_size[0]))
    fs.write("image_height", int(intr.image_size[1]))
    fs.write("camera_matrix", np.asarray(intr.K, np.float64))
    fs.write("distortion_coefficients", np.asarray(intr.dist, np.float64).reshape(1, -1))
    if "rms_px" in intr.extra:
        fs.write("avg_reprojection_error", float(intr.extra["rms_px"]))
    return fs.releaseAndGetString()


def _row(values: np.ndarray) -> str:
    return "[" + ", ".join(repr(float(v)) for v in np.asarray(values).ravel()) + "]"


def ros_camera_info_yaml(intr: Intrinsics) -> str:
    """``camera_calibration_parsers`` format (what ``camera_info_url`` files hold).

    ROS's ``plumb_bob`` model is OpenCV's k1, k2, p1, p2, k3; ``rational_polynomial`` takes 8.
    """
    d = np.asarray(intr.dist, np.float64).ravel()
    if len(d) <= 5:
        model, d = "plumb_bob", np.concatenate([d, np.zeros(5 - len(d))])
    else:
        model, d = "rational_polynomial", np.concatenate([d, np.zeros(8)])[:8]
    K = np.asarray(intr.K, np.float64)
    P = np.column_stack([K, np.zeros(3)])
    w, h = intr.image_size
    return (f"image_width: {int(w)}\n"
            f"image_height: {int(h)}\n"
            f"camera_name: {intr.camera}\n"
            f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {_row(K)}\n"
            f"distortion_model: {model}\n"
            f"distortion_coefficients:\n  rows: 1\n  cols: {len(d)}\n  data: {_row(d)}\n"
            f"rectification_matrix:\n  rows: 3\n  cols: 3\n  data: {_row(np.eye(3))}\n"
            f"projection_matrix:\n  rows: 3\n  cols: 4\n  data: {_row(P)}\n")


def write_opencv_yaml(path: str | Path, intr: Intrinsics) -> None:
    write_text(path, opencv_yaml(intr))


def write_ros_yaml(path: str | Path, intr: Intrinsics) -> None:
    write_text(path, ros_camera_info_yaml(intr))
