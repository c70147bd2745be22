"""Camera intrinsics from ChArUco board images (OpenCV's CharucoDetector + calibrateCamera).

The default board is OpenCV's tutorial board (calibrate_camera_charuco -w=5 -h=7 -sl=0.04
-ml=0.02 -d=10): 5 x 7 squares of 40 mm, 20 mm markers of DICT_6X6_250, the board in OpenCV's
tutorial photos. Any other board is given by its flags.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserError
from .camera import CameraInfo
from .maps import get_dictionary

# Tried when the board's own dictionary finds no marker, to say which one the board is printed in.
PROBE_DICTIONARIES = ("DICT_4X4_1000", "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
                      "DICT_APRILTAG_36h11")
MAX_SANE_COEFFICIENT = 50.0  # the Clover's wide-angle lens needs 0.57 at most; hundreds is a fit gone wild
OUTLIER_IMAGE_PX = 1.0  # an image this far above the others' median reprojection error is named
MIN_IMAGES = 4  # with the board found in them
MIN_DISTINCT_VIEWS = 3  # Zhang's method needs three views of a plane in different poses for fx, fy, cx, cy
# Two views whose common ChArUco corners moved less than this (median) are the same view: the
# solver counts them twice but they constrain nothing more than one. OpenCV's four tutorial
# photos are 17-83 px apart.
SAME_VIEW_PX = 1.5
MIN_COMMON_CORNERS = 4
# A 1-sigma above this is a fit the views do not pin down: the focal length as a share of itself
# (2 % of it is 2 % of every distance the estimator measures), the principal point of the image's side.
MAX_FOCAL_STD = 0.02
MAX_CENTRE_STD = 0.02


@dataclass(frozen=True)
class BoardSpec:
    squares_x: int = 5
    squares_y: int = 7
    square_m: float = 0.04
    marker_m: float = 0.02
    dictionary: str = "DICT_6X6_250"

    def board(self):
        import cv2

        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m,
                                      get_dictionary(self.dictionary))

    @property
    def n_markers(self) -> int:
        return self.squares_x * self.squares_y // 2


@dataclass(frozen=True)
class Calibration:
    camera: CameraInfo
    rms_px: float
    images_used: int
    images_total: int
    per_image_rms_px: tuple = ()  # (name, px) of every image used
    warnings: tuple = ()  # the fit is written but looks wrong: one line each
    # 1-sigma of fx, fy, cx, cy in px, from the solver's covariance (calibrateCameraExtended); None
    # for the equidistant model, whose OpenCV solver does not give it
    std_px: tuple | None = None
    skipped: tuple = ()  # (name, why) of every image left out
    same_views: tuple = ()  # groups (tuples of names) of images that show one view

    def lines(self) -> list[str]:
        """What calibrate prints: the intrinsics with their 1-sigma, the error, the images."""
        K = self.camera.K
        vals = (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        if self.std_px is None:
            intr = " ".join(f"{n} {v:.2f}" for n, v in zip(("fx", "fy", "cx", "cy"), vals)) + " (no 1-sigma: " \
                   f"OpenCV's {self.camera.model} solver gives none)"
        else:
            intr = " ".join(f"{n} {v:.2f} ± {e:.2f}" for n, v, e in zip(("fx", "fy", "cx", "cy"), vals, self.std_px))
        out = [f"{self.camera.width}x{self.camera.height}, {intr} px (1-sigma); reprojection RMS {self.rms_px:.3f} px "
               f"over {self.images_used} of {self.images_total} images",
               "per image: " + ", ".join(f"{n} {e:.2f} px" for n, e in self.per_image_rms_px)]
        if self.skipped:
            out.append("left out: " + ", ".join(f"{n} ({why})" for n, why in self.skipped))
        return out


def _names(images, names):
    return list(names) if names is not None else [f"image {k}" for k in range(len(images))]


def calibrate(images: list, spec: BoardSpec = BoardSpec(), model: str = "plumb_bob",
              min_corners: int = 6, names: list | None = None) -> Calibration:
    import cv2

    from .estimator import to_gray8

    if not images:
        raise UserError("calibrate: no images")
    names = _names(images, names)
    board = spec.board()
    det = cv2.aruco.CharucoDetector(board)
    size = images[0].shape[1], images[0].shape[0]
    obj_all, img_all, used, views, skipped = [], [], [], [], []
    marker_ids: list = []  # per image, the board dictionary's markers found
    for name, im in zip(names, images):
        gray = to_gray8(im)
        if (gray.shape[1], gray.shape[0]) != size:
            raise UserError(f"calibrate: {name} is {gray.shape[1]}x{gray.shape[0]} but {names[0]} is "
                            f"{size[0]}x{size[1]}; calibrate with images of one size (the camera's)")
        ch_corners, ch_ids, _, mk_ids = det.detectBoard(gray)
        marker_ids.append(() if mk_ids is None else tuple(int(i) for i in mk_ids.reshape(-1)))
        n_corners = 0 if ch_ids is None else len(ch_ids)
        obj = img = None
        if n_corners >= min_corners:
            obj, img = board.matchImagePoints(ch_corners, ch_ids)
        if obj is None or len(obj) < min_corners:
            skipped.append((name, f"board not found: {len(marker_ids[-1])} {spec.dictionary} markers, {n_corners} "
                                  f"ChArUco corners, {min_corners} needed"))
            continue
        obj_all.append(obj.astype(np.float32))
        img_all.append(img.astype(np.float32))
        used.append(name)
        views.append((np.asarray(ch_ids).reshape(-1), np.asarray(ch_corners, float).reshape(-1, 2)))
    if not obj_all:
        raise UserError(f"calibrate: the board was found in 0 of {len(images)} images; need at least {MIN_IMAGES}: "
                        + _diagnose(images, marker_ids, spec))
    same = same_views(views, used)
    distinct = len(used) - sum(len(g) - 1 for g in same)
    if len(obj_all) < MIN_IMAGES or distinct < MIN_DISTINCT_VIEWS:
        raise UserError(_too_few(len(obj_all), len(images), distinct, same, skipped))
    # A copy of a view is fitted once: the solver would weigh that view twice, pulling the
    # intrinsics toward it (OpenCV's four photos with one of them twice: cy 14 px, fx 13 px off)
    # while the smaller residual makes the fit look tighter.
    copies = {n for g in same for n in g[1:]}
    keep = [k for k, n in enumerate(used) if n not in copies]
    obj_all, img_all, used = [obj_all[k] for k in keep], [img_all[k] for k in keep], [used[k] for k in keep]
    if model == "equidistant":
        K, D = np.eye(3), np.zeros((4, 1))
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        o = [x.reshape(-1, 1, 3).astype(np.float64) for x in obj_all]
        i = [x.reshape(-1, 1, 2).astype(np.float64) for x in img_all]
        try:
            rms, K, D, rvecs, tvecs = cv2.fisheye.calibrate(o, i, size, K, D, flags=flags)
        except cv2.error:
            raise UserError("calibrate: the equidistant (fisheye) fit did not converge on these views; "
                            "add views with the board near the image's corners, or use --model plumb_bob")
        per = [_rms(cv2.fisheye.projectPoints(oo, r, t, K, D)[0], ii) for oo, ii, r, t in zip(o, i, rvecs, tvecs)]
        std = None
    else:
        flags = cv2.CALIB_RATIONAL_MODEL if model == "rational_polynomial" else 0
        rms, K, D, rvecs, tvecs, std_intr, _, _ = cv2.calibrateCameraExtended(obj_all, img_all, size, None, None,
                                                                             flags=flags)
        per = [_rms(cv2.projectPoints(oo, r, t, K, D)[0], ii) for oo, ii, r, t in zip(obj_all, img_all, rvecs, tvecs)]
        std = tuple(float(v) for v in np.asarray(std_intr, float).reshape(-1)[:4])
    cam = CameraInfo(size[0], size[1], np.asarray(K, float), np.asarray(D, float).reshape(-1), model, "camera")
    warnings = [f"{n}: left out, {why}" for n, why in skipped]
    warnings += [f"{' and '.join(g)} show the same view (their ChArUco corners lie within {SAME_VIEW_PX:g} px): "
                 f"fitted once ({g[0]}), the copies add nothing; take other views instead"
                 for g in same]
    warnings += std_warnings(cam, std)
    warnings += fit_warnings(cam, per, used)
    return Calibration(cam, float(rms), len(obj_all), len(images), tuple(zip(used, per)), tuple(warnings), std,
                       tuple(skipped), tuple(same))


def same_views(views, names) -> list[tuple]:
    """Groups of names whose images show the board where another of the group does: the median
    distance over their common ChArUco corners under SAME_VIEW_PX (a copy of a file, or a photo
    taken again without moving). `views`: (ids, (N, 2) corners) per image."""
    parent = list(range(len(views)))

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for a in range(len(views)):
        for b in range(a + 1, len(views)):
            common, ia, ib = np.intersect1d(views[a][0], views[b][0], return_indices=True)
            if len(common) < MIN_COMMON_CORNERS:
                continue
            moved = np.linalg.norm(views[a][1][ia] - views[b][1][ib], axis=1)
            if float(np.median(moved)) < SAME_VIEW_PX:
                parent[root(b)] = root(a)
    groups: dict = {}
    for k in range(len(views)):
        groups.setdefault(root(k), []).append(names[k])
    return [tuple(g) for g in groups.values() if len(g) > 1]


def _too_few(found: int, total: int, distinct: int, same, skipped) -> str:
    """The board was found (so the layout and dictionary match), but in too few distinct views."""
    if distinct < found:
        copies = "; ".join(" = ".join(g) for g in same)
        what = f"the board was found in {found} of {total} images but they show only {distinct} distinct " \
               f"view{'s' if distinct != 1 else ''} ({copies})"
    else:
        what = f"the board was found in {found} of {total} images"
    left = f"; left out: {', '.join(f'{n} ({why})' for n, why in skipped)}" if skipped else ""
    return (f"calibrate: too few images: {what}; need at least {MIN_IMAGES} images of at least {MIN_DISTINCT_VIEWS} "
            f"distinct views (10-20 are better): photograph the board tilted, at several distances and reaching the "
            f"image's corners{left}")


def std_warnings(cam: CameraInfo, std) -> list[str]:
    """The intrinsics the views leave loose: a focal length's 1-sigma above MAX_FOCAL_STD of it, the
    principal point's above MAX_CENTRE_STD of the image's side."""
    if std is None:
        return []
    K = cam.K
    loose = []
    for name, v, e, scale, limit in (("fx", K[0, 0], std[0], K[0, 0], MAX_FOCAL_STD),
                                     ("fy", K[1, 1], std[1], K[1, 1], MAX_FOCAL_STD),
                                     ("cx", K[0, 2], std[2], cam.width, MAX_CENTRE_STD),
                                     ("cy", K[1, 2], std[3], cam.height, MAX_CENTRE_STD)):
        if not e <= limit * abs(scale):  # a NaN sigma is loose too
            of = "of it" if name in ("fx", "fy") else f"of the image's {'width' if name == 'cx' else 'height'}"
            loose.append(f"{name} {v:.1f} ± {e:.1f} px ({100 * e / abs(scale):.1f} % {of})")
    if not loose:
        return []
    return [f"the views leave the intrinsics loose: {', '.join(loose)} (1-sigma): "
            f"add views, tilted up to 45 degrees, at several distances and reaching the image's corners"]


def _rms(projected, observed) -> float:
    d = np.asarray(projected, float).reshape(-1, 2) - np.asarray(observed, float).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def _diagnose(images, marker_ids, spec: BoardSpec) -> str:
    """Why the board was not found: the dictionary (no marker at all) or the board's layout
    (markers, but no ChArUco corners between them)."""
    from .estimator import make_detector, to_gray8

    with_markers = [ids for ids in marker_ids if ids]
    if not with_markers:
        own = spec.dictionary.rsplit("_", 1)[0]
        for name in PROBE_DICTIONARIES:
            if name.rsplit("_", 1)[0] == own:
                continue
            for im in images[:4]:
                gray = to_gray8(im)
                _, ids, _ = make_detector(gray.shape[1], name).detectMarkers(gray)
                if ids is not None and len(ids) >= 2:
                    if name.endswith("_1000") and int(ids.max()) < 250:
                        name = name.replace("_1000", "_250")
                    return (f"no {spec.dictionary} markers in any image, but {name} markers are there: "
                            f"give --dictionary {name}")
        return (f"no {spec.dictionary} markers in any image, nor of the other common dictionaries: is the board "
                f"in view, lit and in focus? (--dictionary names the board's)")
    seen = sorted({i for ids in with_markers for i in ids})
    beyond = f"; ids up to {seen[-1]} are seen, so the board is larger" if seen[-1] >= spec.n_markers else ""
    return (f"{spec.dictionary} markers were found in {len(with_markers)} of {len(images)} images but too few "
            f"ChArUco corners between them: the board's layout does not match --squares-x {spec.squares_x} "
            f"--squares-y {spec.squares_y} (a board of {spec.n_markers} markers, ids 0..{spec.n_markers - 1}{beyond}) "
            f"or --square-m {spec.square_m:g} / --marker-m {spec.marker_m:g}")


def fit_warnings(cam: CameraInfo, per_image_rms_px, names) -> list[str]:
    """What makes a fit suspect although the solver converged: coefficients no lens has, a model
    that cannot be inverted at the image's corners (undistorting them fails, so the estimator
    would misplace every marker there), and images far worse than the rest."""
    out = []
    per = list(per_image_rms_px)
    listing = ", ".join(f"{n} {e:.2f} px" for n, e in zip(names, per))
    # radial terms only: k1 k2 (p1 p2) k3 k4 k5 k6 for OpenCV's layout, k1..k4 for the fisheye
    radial = cam.D[:4] if cam.fisheye else cam.D[[k for k in (0, 1, 4, 5, 6, 7) if k < cam.D.size]]
    big = float(np.max(np.abs(radial))) if radial.size else 0.0
    if big > MAX_SANE_COEFFICIENT:
        ks = ", ".join(f"{v:.4g}" for v in cam.D[:min(cam.D.size, 8)])
        out.append(f"distortion coefficients [{ks}] (largest {big:.4g}) are no lens's: the views do not constrain "
                   f"the {cam.model} model; add views with the board near the image's corners, or use plumb_bob "
                   f"(per image: {listing})")
    bad = _uninvertible_at_corners(cam)
    if bad:
        out.append(f"the {cam.model} fit cannot be inverted at the image's corner{'s' if len(bad) > 1 else ''} "
                   f"{', '.join(bad)}: markers there would be misplaced; add views reaching the corners or use "
                   f"another --model (per image: {listing})")
    if len(per) >= 3:
        med = float(np.median(per))
        for n, e in zip(names, per):
            if e > med + OUTLIER_IMAGE_PX and e > 2 * med:
                out.append(f"{n}: reprojection {e:.2f} px against a median of {med:.2f} px: the board may be "
                           f"misdetected or blurred in it; remove it and calibrate again")
    return out


def _uninvertible_at_corners(cam: CameraInfo) -> list[str]:
    """Image corners whose undistorted ray does not project back to them (1 px), or where the
    distortion folds (the image radius stops growing along the way from the centre)."""
    w, h = cam.width - 1, cam.height - 1
    corners = {"top-left": (0, 0), "top-right": (w, 0), "bottom-right": (w, h), "bottom-left": (0, h)}
    bad = []
    for name, px in corners.items():
        px = np.array([px], float)
        try:
            n = cam.undistort_to_normalized(px)[0]
        except Exception:  # noqa: BLE001 - OpenCV's solver failing is the finding itself
            bad.append(name)
            continue
        if not np.all(np.isfinite(n)):
            bad.append(name)
            continue
        # Along the ray from the optical axis to the corner's, the pixel radius must only grow.
        t = np.linspace(0.0, 1.0, 41)[1:]
        rays = np.column_stack([t * n[0], t * n[1], np.ones_like(t)])
        proj = cam.project(rays)
        back = proj[-1]
        r = np.linalg.norm(proj - cam.K[:2, 2], axis=1)
        if not np.all(np.isfinite(proj)) or np.linalg.norm(back - px[0]) > 1.0 or np.any(np.diff(r) <= 0):
            bad.append(name)
    return bad


def load_folder(folder: str | Path) -> tuple[list[str], list]:
    """(file names, grey images) of a folder, in name order."""
    from .capture import IMAGE_EXTS, read_image

    p = Path(folder)
    if not p.is_dir():
        raise UserError(f"calibrate: {folder} is not a folder of images")
    files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXTS)
    if not files:
        raise UserError(f"calibrate: no images ({', '.join(IMAGE_EXTS)}) in {folder}")
    fix = "remove it from the folder or replace it"
    return [f.name for f in files], [read_image(f, who="calibrate: ", fix=fix) for f in files]


def load_images(folder: str | Path) -> list:
    return load_folder(folder)[1]
