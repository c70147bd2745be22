"""Camera intrinsics in ROS camera_info YAML (what the Clover ships) and the camera's extrinsics.

Models: ``plumb_bob`` (k1 k2 p1 p2 k3; the Clover writes 8 coefficients under this name, which
is OpenCV's rational layout, so we read it as such), ``rational_polynomial`` (8) and
``equidistant`` (fisheye, k1..k4). Pixel coordinates follow OpenCV: (0, 0) is the centre of the
top-left pixel.

Extrinsics are given as the Clover's static transform base_link -> camera optical frame
(x y z yaw pitch roll; base_link is ROS FLU body, optical is x right, y down, z out of the lens).
Default: facing down, cable backward, ``0.05 0 -0.07 -pi/2 0 pi``; for markers on the ceiling,
facing up, cable backward, ``0.05 0 0.07 pi/2 0 0`` (main_camera.launch's direction_z: up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..yamlio import Fields, load_yaml
from .maps import rot_zyx

MODELS = ("plumb_bob", "rational_polynomial", "equidistant")
CALIBRATION_DIR = Path(__file__).resolve().parents[2] / "calibration"
CLOVER_EXTRINSICS = (0.05, 0.0, -0.07, -math.pi / 2, 0.0, math.pi)
CLOVER_EXTRINSICS_UP = (0.05, 0.0, 0.07, math.pi / 2, 0.0, 0.0)
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CameraInfo:
    width: int
    height: int
    K: np.ndarray  # (3, 3)
    D: np.ndarray  # (n,)
    model: str = "plumb_bob"
    name: str = "camera"
    source: str = "<built-in>"

    @property
    def fisheye(self) -> bool:
        return self.model == "equidistant"

    def rescaled(self, width: int, height: int) -> "CameraInfo":
        """The same lens at another resolution (same field of view and aspect)."""
        sx, sy = width / self.width, height / self.height
        if abs(sx - sy) > 1e-3:
            raise ConfigError(self.source, "image size", f"cannot rescale {self.width}x{self.height} to "
                              f"{width}x{height}: the aspect ratio differs; calibrate at that size")
        # Scale K directly, as ROS's image_proc resize and the Clover do (640x480 cx 320 -> 160):
        # the quarter-pixel a pixel-centre convention would add is below any calibration's error.
        K = self.K.copy()
        K[0, :] *= sx
        K[1, :] *= sy
        return replace(self, width=width, height=height, K=K)

    def check_size(self, width: int, height: int) -> None:
        if (width, height) != (self.width, self.height):
            raise ConfigError(self.source, "image size", f"calibrated at {self.width}x{self.height} but the frames "
                              f"are {width}x{height}; give the calibration for that size (--camera-info), or set "
                              f"vision.rescale_camera_info: true in the --config file to scale it (same aspect only)")

    def project(self, pts_cam: np.ndarray) -> np.ndarray:
        """(N, 3) points in the optical frame -> (N, 2) pixels, with distortion."""
        import cv2

        p = np.ascontiguousarray(pts_cam, dtype=np.float64).reshape(-1, 1, 3)
        z = np.zeros(3)
        if self.fisheye:
            out, _ = cv2.fisheye.projectPoints(p, z, z, self.K, self.D[:4])
        else:
            out, _ = cv2.projectPoints(p, z, z, self.K, self.D)
        return out.reshape(-1, 2)

    def undistort_to_normalized(self, px: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 2) ideal normalized coordinates (x/z, y/z)."""
        import cv2

        p = np.ascontiguousarray(px, dtype=np.float64).reshape(-1, 1, 2)
        if self.fisheye:
            out = cv2.fisheye.undistortPoints(p, self.K, self.D[:4])
        else:
            out = cv2.undistortPoints(p, self.K, self.D, None, None, None,
                                          (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10))
        return out.reshape(-1, 2)


def clover_camera(width: int = 320, height: int = 240) -> CameraInfo:
    """The Clover 4.2 wide-angle camera (its shipped 640x480 calibration), at any 4:3 size."""
    base = CameraInfo(640, 480, np.array([[332.48, 0.0, 320.0], [0.0, 333.18, 240.0], [0.0, 0.0, 1.0]]),
                      np.array([0.21536, -0.11747, -0.000306, -0.000109, -0.004537, 0.57309, -0.12757, -0.02861]),
                      "plumb_bob", "clover4_camera")
    return base if (width, height) == (640, 480) else base.rescaled(width, height)


def _matrix(f: Fields, key: str, rows: int, cols: int | None) -> np.ndarray:
    mf = f.sub(key)
    r = mf.number("rows", rows, 1, 1000, integer=True)
    c = mf.number("cols", cols or 1, 1, 1000, integer=True)
    data = mf.raw("data", None)
    mf.done()
    if not isinstance(data, list) or len(data) != r * c or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in data):
        mf.fail("data", f"must be a list of {r * c} finite numbers")
    if cols is not None and (r, c) != (rows, cols):
        mf.fail("rows", f"must be {rows}x{cols}, got {r}x{c}")
    return np.array(data, dtype=float).reshape(r, c)


def parse_camera_info(data, source: str) -> CameraInfo:
    f = Fields(data, source, "")
    w = f.number("image_width", 0, 1, 20000, integer=True) if f.has("image_width") else f.fail("image_width", "missing")
    h = f.number("image_height", 0, 1, 20000, integer=True) if f.has("image_height") else f.fail("image_height", "missing")
    name = f.text("camera_name", "camera") or "camera"
    if not f.has("camera_matrix"):
        f.fail("camera_matrix", "missing")
    K = _matrix(f, "camera_matrix", 3, 3)
    model = f.choice("distortion_model", "plumb_bob", MODELS)
    D = _matrix(f, "distortion_coefficients", 1, None).reshape(-1) if f.has("distortion_coefficients") else np.zeros(5)
    for key in ("rectification_matrix", "projection_matrix"):
        if f.has(key):
            _matrix(f, key, 3, 3 if key == "rectification_matrix" else 4)
    f.done()
    need = {"plumb_bob": (4, 5, 8, 12, 14), "rational_polynomial": (8, 12, 14), "equidistant": (4,)}[model]
    if D.size not in need:
        f.fail("distortion_coefficients", f"{model} takes {' or '.join(map(str, need))} coefficients, got {D.size}")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1 or K[1, 0] or K[2, 0] or K[2, 1]:
        f.fail("camera_matrix", "must be [fx 0 cx; 0 fy cy; 0 0 1] with fx, fy > 0")
    if not (0 <= K[0, 2] < w and 0 <= K[1, 2] < h):
        f.fail("camera_matrix", f"principal point ({K[0, 2]:g}, {K[1, 2]:g}) lies outside the {w}x{h} image")
    return CameraInfo(int(w), int(h), K, D, model, name, source)


def load_camera_info(path: str | Path) -> CameraInfo:
    p = Path(path)
    if not p.exists() and p.parent == Path(".") and (CALIBRATION_DIR / p.name).exists():
        p = CALIBRATION_DIR / p.name
    return parse_camera_info(load_yaml(p, "camera_info"), str(path))


def _row(name: str, m: np.ndarray) -> list[str]:
    r, c = (1, m.size) if m.ndim == 1 else m.shape
    data = ", ".join(f"{v:.10g}" for v in np.asarray(m).reshape(-1))
    return [f"{name}:", f"  rows: {r}", f"  cols: {c}", f"  data: [{data}]"]


def camera_info_text(cam: CameraInfo) -> str:
    P = np.hstack([cam.K, np.zeros((3, 1))])
    lines = [f"image_width: {cam.width}", f"image_height: {cam.height}", f"camera_name: {cam.name}"]
    lines += _row("camera_matrix", cam.K)
    lines += [f"distortion_model: {cam.model}"]
    lines += _row("distortion_coefficients", cam.D)
    lines += _row("rectification_matrix", np.eye(3))
    lines += _row("projection_matrix", P)
    return "\n".join(lines) + "\n"


def save_camera_info(cam: CameraInfo, path: str | Path):
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(camera_info_text(cam))


@dataclass(frozen=True)
class Extrinsics:
    """Camera optical frame in the body: X_body = R_body_cam X_cam + t_body_m (body FRD)."""

    R_body_cam: np.ndarray
    t_body_m: np.ndarray

    @staticmethod
    def from_clover(x: float, y: float, z: float, yaw: float, pitch: float, roll: float) -> "Extrinsics":
        """From the Clover's base_link (FLU) -> optical transform, as in its launch files."""
        R_flu = rot_zyx(yaw, pitch, roll)
        return Extrinsics(FLU_TO_FRD @ R_flu, FLU_TO_FRD @ np.array([x, y, z]))


def clover_extrinsics(placement: str = "floor") -> tuple:
    """The Clover's camera mounting for markers on the floor (looking down) or the ceiling (up)."""
    return CLOVER_EXTRINSICS_UP if placement == "ceiling" else CLOVER_EXTRINSICS


def optical_axis_down(extrinsics: tuple) -> float:
    """The down component (body FRD) of where a base_link -> optical transform points the lens:
    near +1 looking down at a floor, near -1 looking up at a ceiling."""
    return float(Extrinsics.from_clover(*extrinsics).R_body_cam[2, 2])


def default_extrinsics(placement: str = "floor") -> Extrinsics:
    return Extrinsics.from_clover(*clover_extrinsics(placement))
