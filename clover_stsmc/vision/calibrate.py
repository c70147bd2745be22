"""Camera intrinsics from ChArUco board images (OpenCV's CharucoDetector + calibrateCamera)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserError
from .camera import CameraInfo
from .maps import get_dictionary


@dataclass(frozen=True)
class BoardSpec:
    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_4X4_250"

    def board(self):
        import cv2

        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m,
                                      get_dictionary(self.dictionary))


@dataclass(frozen=True)
class Calibration:
    camera: CameraInfo
    rms_px: float
    images_used: int
    images_total: int


def calibrate(images: list, spec: BoardSpec = BoardSpec(), model: str = "plumb_bob",
              min_corners: int = 6) -> Calibration:
    import cv2

    if not images:
        raise UserError("calibrate: no images")
    board = spec.board()
    det = cv2.aruco.CharucoDetector(board)
    size = images[0].shape[1], images[0].shape[0]
    obj_all, img_all = [], []
    for im in images:
        if (im.shape[1], im.shape[0]) != size:
            raise UserError(f"calibrate: images differ in size ({im.shape[1]}x{im.shape[0]} vs {size[0]}x{size[1]})")
        gray = im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)
        ch_corners, ch_ids, _, _ = det.detectBoard(gray)
        if ch_ids is None or len(ch_ids) < min_corners:
            continue
        obj, img = board.matchImagePoints(ch_corners, ch_ids)
        if obj is None or len(obj) < min_corners:
            continue
        obj_all.append(obj.astype(np.float32))
        img_all.append(img.astype(np.float32))
    if len(obj_all) < 4:
        raise UserError(f"calibrate: the board was found in {len(obj_all)} of {len(images)} images; need at least 4 "
                        f"(check --squares-x/-y, --square-m, --marker-m and the dictionary)")
    if model == "equidistant":
        K, D = np.eye(3), np.zeros((4, 1))
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        rms, K, D, _, _ = cv2.fisheye.calibrate([o.reshape(-1, 1, 3).astype(np.float64) for o in obj_all],
                                                [i.reshape(-1, 1, 2).astype(np.float64) for i in img_all],
                                                size, K, D, flags=flags)
    else:
        flags = cv2.CALIB_RATIONAL_MODEL if model == "rational_polynomial" else 0
        rms, K, D, _, _ = cv2.calibrateCamera(obj_all, img_all, size, None, None, flags=flags)
    cam = CameraInfo(size[0], size[1], np.asarray(K, float), np.asarray(D, float).reshape(-1), model, "camera")
    return Calibration(cam, float(rms), len(obj_all), len(images))


def load_images(folder: str | Path) -> list:
    import cv2

    from .capture import IMAGE_EXTS

    p = Path(folder)
    if not p.is_dir():
        raise UserError(f"calibrate: {folder} is not a folder of images")
    files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXTS)
    if not files:
        raise UserError(f"calibrate: no images ({', '.join(IMAGE_EXTS)}) in {folder}")
    out = []
    for f in files:
        im = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        if im is None:
            raise UserError(f"calibrate: {f} cannot be read as an image")
        out.append(im)
    return out
