"""Frames in, the vehicle's pose in the map frame (and NED) out.

One PnP over the corners of every detected map marker (the Clover's board pose), then what the
Clover does not do: outlier rejection (unknown ids, a marker whose corners disagree with the
rest, a high reprojection error, a jump no vehicle can make), a quality figure with every pose,
and known tilt (roll and pitch from PX4's attitude at the frame's time; position and yaw solved),
the default when few markers are seen.

Points are undistorted to ideal normalized coordinates once, so every model (plumb_bob,
rational, fisheye) goes through the same pinhole solver, and each solver iteration skips the
distortion polynomial.
"""

from __future__ import annotations

import logging
import math
import numbers
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import UserError
from . import kernels as VK
from .camera import CameraInfo, Extrinsics, default_extrinsics
from .maps import MarkerMap, get_dictionary, map_frame_in_ned

log = logging.getLogger(__name__)

ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # a floor map's; its own inverse
REFINEMENTS = {"none": 0, "subpix": 1, "contour": 2, "apriltag": 3}
# Tried on frames that show no map marker, to tell a user whose map names the wrong dictionary
# (a Clover .txt map cannot name one): the largest of each family, since the smaller ones of a
# family are its first codes.
PROBE_DICTIONARIES = ("DICT_4X4_1000", "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
                      "DICT_APRILTAG_36h11")


class ImageError(UserError, ValueError):
    """An image the estimator cannot take: said in one line (a ValueError to API callers)."""


def to_gray8(image) -> np.ndarray:
    """8-bit grey from what a caller may hand in. Converted where the meaning is unambiguous:
    BGR / BGRA / (H, W, 1) to grey, uint16 over its full range (x 255/65535), float in [0, 1]
    (x 255). Anything else is refused in one line."""
    import cv2

    if image is None:
        raise ImageError("image is None (cv2.imread returns None for a file it cannot read or find); check the path")
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a numpy array (H, W) or (H, W, 3), got {type(image).__name__}")
    if image.size == 0:
        raise ImageError(f"image is empty (shape {image.shape})")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] not in (3, 4) or image.ndim not in (2, 3):
        raise ImageError(f"image of shape {image.shape}: expected grey (H, W) or BGR/BGRA (H, W, 3|4) channels")
    if image.dtype == np.uint8:
        pass
    elif image.dtype == np.uint16:
        image = (image.astype(np.float32) * (255.0 / 65535.0) + 0.5).astype(np.uint8)
    elif image.dtype in (np.float32, np.float64):
        lo, hi = float(np.min(image)), float(np.max(image))
        if not (math.isfinite(lo) and math.isfinite(hi) and lo >= 0.0 and hi <= 1.0):
            raise ImageError(f"float image with values in [{lo:g}, {hi:g}]: give uint8 (0..255) or a float image "
                             f"scaled to [0, 1]")
        image = (image.astype(np.float32) * 255.0 + 0.5).astype(np.uint8)
    else:
        raise ImageError(f"image of dtype {image.dtype}: give uint8, uint16 or float in [0, 1]")
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return np.ascontiguousarray(image)


@dataclass(frozen=True)
class DetectorConfig:
    corner_refinement: str = "contour"  # the Clover's choice
    min_marker_perimeter_rate_320: float = 0.075  # the Clover's 320x240 value; scaled with the width
    adaptive_thresh_win_size_min: int = 3
    adaptive_thresh_win_size_max: int = 23
    adaptive_thresh_win_size_step: int = 10
    adaptive_thresh_constant: float = 7.0
    polygonal_approx_accuracy_rate: float = 0.03
    track_window: bool = True  # one threshold window sized from the last pose while tracking


@dataclass(frozen=True)
class EstimatorConfig:
    known_tilt: str = "auto"  # auto: when fewer than known_tilt_below markers are seen; always; never
    known_tilt_below: int = 2
    max_reprojection_px: float = 2.0
    max_speed_mps: float = 5.0  # a pose further from the last than this allows is a jump
    jump_margin_m: float = 0.15
    max_accel_mps2: float = 15.0  # beyond the constant-velocity prediction, per frame interval
    max_tilt_disagreement_deg: float = 8.0  # against PX4's roll and pitch at the frame's time
    reacquire_after_s: float = 1.0  # after this long without a pose, any consistent pose is accepted
    seed_max_age_s: float = 0.3
    # A single marker read with a wrong id (a corrupted bit at the frame's edge) gives a pose a whole
    # grid step away that nothing contradicts: acquire on two markers, then track on one.
    min_markers_acquire: int = 2
    single_marker_gap_s: float = 0.12
    # A wrong but plausible map (mirrored, shifted ids) fits a few markers and drops the rest as
    # outliers: when more than consensus_min_seen map markers are seen, at least this fraction of
    # them must agree on the pose.
    consensus_fraction: float = 0.5
    consensus_min_seen: int = 3
    dictionary_probe_every_s: float = 1.0  # while no map marker is seen, try the other dictionaries this often
    # The claimed sigma's corner error model (see vision/kernels.py, position_std): independent noise in
    # the frame's pixels; the common shrink in pixels of a 320 px wide frame, scaled with the width
    # (a lens's blur spans more pixels of a finer frame: 0.6 px fits rendered 320x240 frames, 1.2 px
    # OpenCV's 640x480 tutorial photos).
    corner_noise_px: float = 0.1
    marker_shrink_px_320: float = 0.6


@dataclass(frozen=True)
class VisionPose:
    t_s: float  # the frame's capture time
    pos_map_m: np.ndarray  # body origin in the map frame
    R_map_body: np.ndarray  # FRD body -> map
    pos_ned_m: np.ndarray
    R_ned_body: np.ndarray
    n_markers: int
    ids: tuple
    reprojection_px: float  # RMS over the corners used
    pos_std_m: np.ndarray  # 1-sigma of pos_ned_m (N, E, D), from the corner error model
    known_tilt: bool

    @property
    def yaw_ned_rad(self) -> float:
        return math.atan2(self.R_ned_body[1, 0], self.R_ned_body[0, 0])

    @property
    def rpy_ned_rad(self) -> tuple:
        R = self.R_ned_body
        return (math.atan2(R[2, 1], R[2, 2]), -math.asin(max(-1.0, min(1.0, R[2, 0]))), self.yaw_ned_rad)


@dataclass
class Stats:
    frames: int = 0
    poses: int = 0
    no_markers: int = 0
    rejected_reprojection: int = 0
    rejected_jump: int = 0
    rejected_acquire: int = 0  # single-marker poses with nothing to confirm them
    rejected_tilt: int = 0  # roll/pitch far from PX4's
    dropped_markers: int = 0  # map markers discarded as outliers
    unknown_ids: int = 0
    duplicate_ids: int = 0  # detections of an id seen more than once in a frame
    gated: int = 0  # map markers far from where the track predicts them
    tracking_misses: int = 0  # frames the one-window detector under-saw, detected again in full
    rejected_consensus: int = 0  # most of the map markers in view disagree: the map is wrong
    dictionary_probes: int = 0  # frames the other dictionaries were tried on
    foreign_dictionary: str = ""  # a dictionary whose markers were seen instead of the map's
    reasons: dict = field(default_factory=dict)  # the whole reason -> frames refused for it
    last_reason: str = ""  # the last refusal, with its figures


@dataclass(frozen=True)
class Detections:
    """A frame's markers as detected, and why each one left out of the pose was ("" where used);
    for drawing them (clover-stsmc vision's page). A frame refused whole says why in
    Stats.last_reason."""

    corners_px: np.ndarray  # (N, 4, 2) as the detector returned them
    ids: np.ndarray  # (N,)
    reasons: list  # (N,) str, a new list every frame: filled in while the frame is solved


def rot_ned(roll: float, pitch: float, yaw: float) -> np.ndarray:
    from .maps import rot_zyx

    return rot_zyx(yaw, pitch, roll)


def make_detector(cam_width: int, dictionary: str, cfg: DetectorConfig = DetectorConfig()):
    import cv2

    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = REFINEMENTS[cfg.corner_refinement]
    # The Clover tunes 0.075 at 320 px and 0.0375 at 640: the same marker size in pixels.
    p.minMarkerPerimeterRate = cfg.min_marker_perimeter_rate_320 * 320.0 / cam_width
    p.adaptiveThreshWinSizeMin = cfg.adaptive_thresh_win_size_min
    p.adaptiveThreshWinSizeMax = cfg.adaptive_thresh_win_size_max
    p.adaptiveThreshWinSizeStep = cfg.adaptive_thresh_win_size_step
    p.adaptiveThreshConstant = cfg.adaptive_thresh_constant
    p.polygonalApproxAccuracyRate = cfg.polygonal_approx_accuracy_rate
    return cv2.aruco.ArucoDetector(get_dictionary(dictionary), p)


# The solvers work on normalized coordinates (see the module's docstring): unit camera, no
# distortion. Read-only: OpenCV only reads them.
_K_NORMALIZED = np.eye(3)
_NO_DISTORTION = np.zeros(0)
_K_NORMALIZED.flags.writeable = False
_NO_DISTORTION.flags.writeable = False


def _undistort_args(cam: CameraInfo):
    """The compiled undistortion's arguments for this camera, or None where OpenCV's call stays:
    fisheye, a tilted sensor, a coefficient count OpenCV refuses, or an OpenCV whose iteration
    differs (4.x's takes every step, 5's damps the ones that raise the error: the two part only
    where it does not converge, at a wide lens's corners). Checked on a grid over the frame, its
    corners included, against the installed OpenCV: the same bits or OpenCV's own call."""
    D = np.asarray(cam.D, dtype=np.float64).reshape(-1)
    if cam.fisheye or D.size not in (4, 5, 8, 12, 14) or (D.size == 14 and (D[12] != 0 or D[13] != 0)):
        return None
    k = np.zeros(14)
    k[:D.size] = D
    K = np.asarray(cam.K, dtype=np.float64)
    args = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), k, VK.UNDISTORT_ITERATIONS,
            VK.UNDISTORT_EPS)
    u, v = np.meshgrid(np.linspace(-0.5, cam.width - 0.5, 41), np.linspace(-0.5, cam.height - 0.5, 31))
    probe = np.ascontiguousarray(np.stack([u.ravel(), v.ravel()], axis=1))
    if not np.array_equal(VK.undistort(probe, *args), cam.undistort_to_normalized(probe), equal_nan=True):
        log.debug("%s: the compiled undistortion differs from this OpenCV's; using OpenCV's", cam.name)
        return None
    return args


def _rodrigues(rvec) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]


class PoseEstimator:
    def __init__(self, marker_map: MarkerMap, camera: CameraInfo, extrinsics: Extrinsics | None = None,
                 detector: DetectorConfig = DetectorConfig(), cfg: EstimatorConfig = EstimatorConfig(),
                 placement: str = "floor", ceiling_height_m: float = 0.0):
        """`placement`: the markers on the floor or on the ceiling (the map frame's z then points
        down, as the Clover's; maps.map_frame_in_ned), `ceiling_height_m` the ceiling map's height
        above the floor NED's origin lies on."""
        self.map, self.cam, self.cfg = marker_map, camera, cfg
        self.placement = placement
        self._R_ned_map, self._o_ned = map_frame_in_ned(placement, ceiling_height_m)
        self._R_map_ned = np.ascontiguousarray(self._R_ned_map.T)
        self.ext = extrinsics or default_extrinsics(placement)
        self._t_body = np.ascontiguousarray(self.ext.t_body_m, dtype=np.float64).reshape(3)
        self.detector_cfg = detector
        self.detector = make_detector(camera.width, marker_map.dictionary, detector)
        self._undistort_args = _undistort_args(camera)
        self._tracking: dict = {}  # window size -> detector with that one threshold window
        # While tracking, look only for the map's own codes (see _map_codes): set by a flight's pose
        # source (ArucoPose) when nothing shows the frames' foreign markers (the camera page).
        self.track_map_ids_only = False
        self._id_tables: dict = {}  # id() of a map-codes-only detector -> the map's ids by code index
        self.cell_m = float(np.median([m.length_m for m in marker_map.markers])) / (
            get_dictionary(marker_map.dictionary).markerSize + 2)
        self.floor_z_m = float(np.median(marker_map.corners()[:, :, 2]))
        self._centres_m = marker_map.corners().mean(axis=1)  # (M, 3), for the tracking gate
        self.stats = Stats()
        self._probe_t = None  # when the other dictionaries were last tried
        self._probe_detectors: dict = {}
        self.last: VisionPose | None = None
        self.detections: Detections | None = None  # the last solved frame's markers
        self._last_cam = None  # (R, t) of the last accepted camera pose (map to camera), the next seed
        self._last_vel = None  # map-frame velocity from the last accepted poses

    # ------------------------------------------------------------------ public
    def set_camera(self, camera: CameraInfo):
        self.cam = camera
        self.detector = make_detector(camera.width, self.map.dictionary, self.detector_cfg)
        self._undistort_args = _undistort_args(camera)
        self._tracking, self._id_tables = {}, {}

    def _map_codes(self, det):
        """The detector `det` with a dictionary of the map's codes only, or None where that could
        change a map marker's reading. OpenCV reads a candidate as the dictionary's first code within
        int(maxCorrectionBits x errorCorrectionRate) bits; at 0 (DICT_4X4_*: 1 x 0.6) only an exact
        match counts, and a code matches one id at most, so every map marker reads the same with
        its id's code alone, at the same corners. What the smaller dictionary does not do: read
        the candidates that are not map markers against the other codes (a candidate that is no
        marker, most of them, is compared with every code in four rotations: with DICT_4X4_250
        and a 100-marker map, 1.31 -> 1.17 ms a frame at 320x240, 2-3.4 m). So a foreign id (not in the
        map) goes uncounted while tracking; a frame detected in full still reports it."""
        d, p = det.getDictionary(), det.getDetectorParameters()
        if int(d.maxCorrectionBits * p.errorCorrectionRate) != 0:
            return None
        ids = sorted({m.id for m in self.map.markers if 0 <= m.id < d.bytesList.shape[0]})
        import cv2

        det = cv2.aruco.ArucoDetector(cv2.aruco.Dictionary(np.ascontiguousarray(d.bytesList[ids]), d.markerSize,
                                                           d.maxCorrectionBits), p)
        self._id_tables[id(det)] = np.array(ids, dtype=int)
        return det

    def _tracking_detector(self):
        """While tracking, one adaptive-threshold window sized to the markers' cells at the last
        pose's height halves the detector's cost (three windows are for not knowing the scale)."""
        if not self.detector_cfg.track_window or self.last is None:
            return None
        # The distance to the markers' plane: the map's z points away from the markers, up from a
        # floor and down from a ceiling, so it is the same difference for both.
        height = float(self.last.pos_map_m[2] - self.floor_z_m)
        if height < 0.3:
            return None
        cell_px = self.cam.K[0, 0] * self.cell_m / height
        win = int(min(max(2 * cell_px + 1, 3), 23)) | 1
        key = (win, self.track_map_ids_only)
        det = self._tracking.get(key)
        if det is None:
            det = make_detector(self.cam.width, self.map.dictionary,
                                replace(self.detector_cfg, adaptive_thresh_win_size_min=win,
                                        adaptive_thresh_win_size_max=win))
            det = self._tracking[key] = (self._map_codes(det) if self.track_map_ids_only else None) or det
        return det

    def detect(self, gray: np.ndarray, detector=None):
        detector = detector or self.detector
        corners, ids, _ = detector.detectMarkers(gray)
        if ids is None:
            return np.zeros((0, 4, 2)), np.zeros(0, dtype=int)
        ids = ids.reshape(-1)
        table = self._id_tables.get(id(detector))
        if table is not None:  # a map-codes-only detector (_map_codes): code index -> the map's id
            ids = table[ids]
        return np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2), ids.astype(int)

    def estimate(self, image: np.ndarray, t_s: float, tilt_rad: tuple | None = None) -> VisionPose | None:
        """Pose of the vehicle at the frame's capture time, or None (see ``stats.reasons``).

        ``tilt_rad``: (roll, pitch) of the body in NED at t_s (from PX4), for known tilt.
        """
        # The stamp orders poses, seeds the track and gates jumps: a NaN would be carried into every
        # pose after it (each comparison with it false), a string fail deep inside with no name.
        if isinstance(t_s, bool) or not isinstance(t_s, numbers.Real):
            raise TypeError(f"t_s must be the frame's capture time in seconds, a finite float; got "
                            f"{type(t_s).__name__} {t_s!r}")
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be the frame's capture time in seconds, a finite float; got {t_s!r}")
        gray = to_gray8(image)
        self.cam.check_size(gray.shape[1], gray.shape[0])
        self.stats.frames += 1
        fresh = self.last is not None and 0 <= t_s - self.last.t_s <= self.cfg.seed_max_age_s
        tracking = self._tracking_detector() if fresh else None
        if tracking is not None:
            corners_px, ids = self.detect(gray, tracking)
            idx = self.map.indices(ids.tolist())
            if len(idx) - idx.count(-1) >= max(2, self.last.n_markers // 2):
                return self.solve(corners_px, ids, t_s, tilt_rad)
            self.stats.tracking_misses += 1
        corners_px, ids = self.detect(gray)
        if self.map.indices(ids.tolist()).count(-1) == len(ids):
            self._probe_dictionaries(gray, t_s)
        return self.solve(corners_px, ids, t_s, tilt_rad)

    def _probe_dictionaries(self, gray: np.ndarray, t_s: float):
        """A frame with no map marker: are there markers of another dictionary? Said once, and
        tried at most every dictionary_probe_every_s (six detectors cost a few frames' time)."""
        if self.stats.foreign_dictionary or (
                self._probe_t is not None and 0 <= t_s - self._probe_t < self.cfg.dictionary_probe_every_s):
            return
        self._probe_t = t_s
        self.stats.dictionary_probes += 1
        own = self.map.dictionary.rsplit("_", 1)[0]  # DICT_4X4_250 -> DICT_4X4: its family
        for name in PROBE_DICTIONARIES:
            if name.rsplit("_", 1)[0] == own or name == self.map.dictionary:
                continue
            det = self._probe_detectors.get(name)
            if det is None:
                det = self._probe_detectors[name] = make_detector(self.cam.width, name, self.detector_cfg)
            _, ids = self.detect(gray, det)
            # Two markers: one can be a pattern in the floor that happens to decode.
            if len(ids) >= 2:
                if name.endswith("_1000"):  # the smaller dictionaries of a family are its first codes
                    name = name.replace("_1000", "_250") if max(ids) < 250 else name
                self.stats.foreign_dictionary = name
                log.warning("%s: the frames show %d markers of %s (ids %s) but the map is %s: "
                            "give the map's dictionary (--dictionary %s, or dictionary: in a YAML map)",
                            self.map.source, len(ids), name, ", ".join(map(str, sorted(ids)[:6])),
                            self.map.dictionary, name)
                return

    def solve(self, corners_px: np.ndarray, ids: np.ndarray, t_s: float, tilt_rad=None) -> VisionPose | None:
        id_list = ids.tolist()  # Python ints: a dict lookup and a set, not numpy calls per marker
        idx_list = self.map.indices(id_list)
        idx = np.array(idx_list, dtype=int)
        self.stats.unknown_ids += idx_list.count(-1)
        keep = idx >= 0
        why = ["" if k >= 0 else "not in the map" for k in idx_list]
        # A map marker exists once: an id seen twice in one frame is a reprint or a misread, and
        # nothing tells which copy is real, so neither is used.
        if len(set(id_list)) < len(id_list):
            u, counts = np.unique(ids, return_counts=True)
            twice = np.isin(ids, u[counts > 1])
            if twice.any():
                self.stats.duplicate_ids += int(twice.sum())
                for k in np.flatnonzero(twice & keep):
                    why[k] = "id seen twice"
                keep &= ~twice
        self.detections = Detections(corners_px, ids, why)
        if not keep.any():
            # The dictionary's hint, where the frame's JSON reason and the page carry it, not only the log.
            foreign = self.stats.foreign_dictionary
            return self._reject("no_markers", "no map markers in view", foreign and (
                f"the map {self.map.source} is {self.map.dictionary} but the frames show {foreign} markers: give "
                f"the map's dictionary, --dictionary {foreign} or dictionary: in a YAML map"))
        n_seen = int(keep.sum())
        obj = self.map.corners()[idx[keep]]  # (M, 4, 3)
        img = self._undistort(corners_px[keep].reshape(-1, 2)).reshape(-1, 4, 2)
        used_ids = ids[keep]
        orig = np.flatnonzero(keep)  # each marker still used: its index among the detections
        fresh = self.last is not None and 0 <= t_s - self.last.t_s <= self.cfg.seed_max_age_s
        if fresh and self._last_cam is not None:
            # While tracking, a map marker can only be near where the last pose puts it: a copy
            # printed elsewhere (and seen alone, so the rule above cannot catch it) is not.
            reach_m = self.cfg.max_speed_mps * (t_s - self.last.t_s) + self.cfg.jump_margin_m
            near = VK.track_gate(self._centres_m[idx[keep]], img, self._last_cam[0], self._last_cam[1], reach_m)
            if not near.all():
                self.stats.gated += int((~near).sum())
                for k in orig[~near]:
                    why[k] = "not where the track expects it"
                obj, img, used_ids, orig = obj[near], img[near], used_ids[near], orig[near]
                if not len(obj):
                    return self._reject("no_markers", "no map marker where the track expects one")
        seed = self._last_cam if fresh else None
        sol = self._solve_camera(obj, img, seed, tilt_rad)
        # The marker whose corners disagree most with the rest (a reprint in the wrong place, a
        # misdetection, a corner pulled by blur at the image's edge) goes and the rest is solved
        # again, while at least two remain: one bad marker pulls the first solution, so the
        # worst is removed one at a time.
        pc = err_px = None
        f = float(self.cam.K[0, 0])
        while sol is not None:
            # (M, 4) squared errors in pixels per corner, the points in the camera, per marker
            _, pc, per, worst, err_px = VK.residuals(obj, img, sol[0], sol[1], f)
            if len(obj) <= 2:
                break
            if per[worst] <= self.cfg.max_reprojection_px ** 2:
                break
            keep = np.arange(len(obj)) != worst
            why[orig[worst]] = f"outlier, {math.sqrt(per[worst]):.1f} px off the rest"
            obj, img, used_ids, orig = obj[keep], img[keep], used_ids[keep], orig[keep]
            self.stats.dropped_markers += 1
            # Seeded from the solution the worst marker pulled: a step away, closer than the last frame's.
            sol = self._solve_camera(obj, img, sol[:2] if seed is not None else None, tilt_rad)
        if n_seen > self.cfg.consensus_min_seen and len(obj) < self.cfg.consensus_fraction * n_seen:
            # Markers are dropped one at a time as outliers; when most of them go, the few that
            # remain are not the truth outvoting a misprint but a map that does not match the floor.
            return self._reject("rejected_consensus", self._disagreement_hint(), f"{len(obj)} of {n_seen} agree")
        if sol is None:
            return self._reject("rejected_reprojection", "no consistent solution")
        R_cm, tvec, known = sol
        if not err_px <= self.cfg.max_reprojection_px:
            return self._reject("rejected_reprojection", "reprojection error above vision.max_reprojection_px",
                                f"{err_px:.2f} px")
        # One marker alone is trusted only right after a pose it continues (a few frames): a copy
        # of a map id printed elsewhere, seen alone after a gap, is indistinguishable from it.
        tracking = self.last is not None and 0 <= t_s - self.last.t_s <= self.cfg.single_marker_gap_s
        if not tracking and len(obj) < self.cfg.min_markers_acquire:
            return self._reject("rejected_acquire", f"acquiring needs {self.cfg.min_markers_acquire} markers",
                                f"{len(obj)} seen")
        pose = self._vehicle_pose(R_cm, tvec, t_s, len(obj), tuple(used_ids.tolist()), err_px, known, pc, img)
        if tilt_rad is not None and not known:
            # PX4's attitude is good to a degree; a PnP that fits wrong markers bends the vehicle.
            r, p, _ = pose.rpy_ned_rad
            off = math.degrees(max(abs(r - tilt_rad[0]), abs(p - tilt_rad[1])))
            if off > self.cfg.max_tilt_disagreement_deg:
                return self._reject("rejected_tilt", "tilt far from PX4's", f"{off:.1f} deg")
        if self.last is not None:
            dt = t_s - self.last.t_s
            if 0 <= dt < self.cfg.reacquire_after_s:
                if self._last_vel is not None:
                    # Where the last motion leads, or where the vehicle was, give or take what it
                    # can accelerate: one noisy pose accepted (9 cm off with the markers under the
                    # vehicle occluded) makes the velocity wrong, and the true poses after it then
                    # all looked a jump, 0.3 s of them, the observer coasting on that noisy pose.
                    d_last = pose.pos_map_m - self.last.pos_map_m
                    jump = min(math.hypot(*(d_last - self._last_vel * dt).tolist()), math.hypot(*d_last.tolist()))
                    limit = 0.5 * self.cfg.max_accel_mps2 * dt * dt + self.cfg.jump_margin_m
                else:
                    jump = math.hypot(*(pose.pos_map_m - self.last.pos_map_m).tolist())
                    limit = self.cfg.max_speed_mps * dt + self.cfg.jump_margin_m
                if jump > limit:
                    return self._reject("rejected_jump", "jump beyond what the vehicle can fly",
                                        f"{jump:.2f} m in {dt:.3f} s")
            if 0.01 <= dt <= 0.3:
                v = (pose.pos_map_m - self.last.pos_map_m) / dt
                self._last_vel = v if self._last_vel is None else 0.5 * (self._last_vel + v)
            else:
                self._last_vel = None
        self.last = pose
        self._last_cam = (R_cm, tvec)
        self.stats.poses += 1
        return pose

    # ------------------------------------------------------------------ internals
    def _disagreement_hint(self) -> str:
        """Why most markers in view disagree, with the three suspects named by what they hold: the map
        (mirrored, shifted), the calibration (another camera's, or another size's: its focal length
        scales every distance, and each marker then lands elsewhere), and the markers' length (a
        marker measured 0.03 m where it is 0.02 looks half again as far as the rest)."""
        lengths = sorted({round(m.length_m, 4) for m in self.map.markers})
        length = f"{lengths[0]:g} m" if len(lengths) == 1 else f"{lengths[0]:g}-{lengths[-1]:g} m"
        c = self.cam
        return (f"most map markers in view disagree: check the map {self.map.source} (mirrored, first id, spacing), "
                f"its marker length ({length}: as printed?) and the calibration (camera_info {c.source}, "
                f"{c.name}: {c.width}x{c.height}, fx {c.K[0, 0]:.0f} px: this camera's, at this size?)")

    def _reject(self, counter: str, reason: str, figures: str = ""):
        """Count a refused frame under its whole reason; the figures (which differ every frame and
        would make every key unique) go only to last_reason."""
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        self.stats.reasons[reason] = self.stats.reasons.get(reason, 0) + 1
        self.stats.last_reason = f"{reason} ({figures})" if figures else reason
        return None

    def _solve_camera(self, obj, img, seed, tilt_rad):
        """The camera pose (R (3, 3) map to camera, t (3,), known tilt used) for the (M, 4, 3) map
        corners seen at the (M, 4, 2) normalized image corners, or None. `seed`: (R, t) of a pose
        close by (the last frame's, while tracking), refined from there."""
        import cv2

        use_tilt = tilt_rad is not None and (
            self.cfg.known_tilt == "always"
            or (self.cfg.known_tilt == "auto" and len(obj) < self.cfg.known_tilt_below))
        if seed is not None:
            # cv2.solvePnP(SOLVEPNP_ITERATIVE) from the seed, compiled: 15 us against 80 (vision/kernels.py).
            R, t, ok = VK.refine_pose(obj, img, seed[0], seed[1], VK.REFINE_MAX_ITERATIONS, VK.REFINE_STEP,
                                      VK.REFINE_DECREASE)
            if not ok:
                return None
        else:
            o = np.ascontiguousarray(obj.reshape(-1, 3))
            i = np.ascontiguousarray(img.reshape(-1, 1, 2))
            K, D = _K_NORMALIZED, _NO_DISTORTION
            try:
                if len(obj) == 1:
                    # A single square is ambiguous in tilt: IPPE gives both solutions.
                    loc = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], float) * 0.5
                    n, rs, ts, errs = cv2.solvePnPGeneric(self._square_local(obj[0], loc), i, K, D,
                                                          flags=cv2.SOLVEPNP_IPPE_SQUARE)
                    cands = [self._local_to_map(obj[0], r, t) for r, t in zip(rs, ts)]
                    if use_tilt:
                        R, t = min(cands, key=lambda c: self._tilt_gap(c[0], tilt_rad))
                    else:
                        R, t = cands[int(np.argmin(np.asarray(errs).reshape(-1)))]
                else:
                    ok, rvec, tvec = cv2.solvePnP(o, i, K, D, flags=cv2.SOLVEPNP_SQPNP)
                    if not ok:
                        return None
                    rvec, tvec = cv2.solvePnPRefineLM(o, i, K, D, rvec, tvec)
                    R, t = _rodrigues(rvec), tvec.reshape(3)
            except cv2.error:
                return None
        if not np.isfinite(R).all() or not np.isfinite(t).all():
            return None
        if use_tilt:
            R, t = self._known_tilt(obj.reshape(-1, 3), img.reshape(-1, 2), R, t, tilt_rad)
        # Points behind the camera: the mirror solution.
        if (obj.reshape(-1, 3) @ R[2] + float(t[2])).min() <= 0:
            return None
        return R, np.ascontiguousarray(t, dtype=np.float64), use_tilt

    @staticmethod
    def _square_local(corners_map, loc):
        side = float(np.linalg.norm(corners_map[1] - corners_map[0]))
        return np.ascontiguousarray(loc * side)

    @staticmethod
    def _local_to_map(corners_map, r, t):
        """Compose the marker-local solution with the marker's pose in the map."""
        c = corners_map
        ex = (c[1] - c[0]) / np.linalg.norm(c[1] - c[0])
        ey = (c[0] - c[3]) / np.linalg.norm(c[0] - c[3])
        R_map_marker = np.column_stack([ex, ey, np.cross(ex, ey)])
        centre = c.mean(axis=0)
        R_cam_marker = _rodrigues(r)
        R_cam_map = R_cam_marker @ R_map_marker.T
        return R_cam_map, np.asarray(t).reshape(3) - R_cam_map @ centre

    def _body_from_R(self, R_cm, tvec):
        R_mc = R_cm.T
        C = -R_mc @ np.asarray(tvec).reshape(3)
        R_mb = R_mc @ self.ext.R_body_cam.T
        return R_mb, C - R_mb @ self.ext.t_body_m

    def _tilt_gap(self, R_cm, tilt_rad) -> float:
        R_mb, _ = self._body_from_R(R_cm, np.zeros(3))
        z_ned = (self._R_ned_map @ R_mb)[2]  # last row: the body axes' down components
        want = rot_ned(tilt_rad[0], tilt_rad[1], 0.0)[2]
        return float(np.linalg.norm(z_ned - want))

    def _camera_from_body(self, yaw: float, p_map, tilt_rad):
        R_mb = self._R_map_ned @ rot_ned(tilt_rad[0], tilt_rad[1], yaw)
        R_mc = R_mb @ self.ext.R_body_cam
        C = np.asarray(p_map) + R_mb @ self.ext.t_body_m
        R_cm = np.ascontiguousarray(R_mc.T)
        return R_cm, -R_cm @ C

    def _known_tilt(self, o, i, R_cm, t, tilt_rad):
        """Gauss-Newton over (yaw, x, y, z) with roll and pitch held at PX4's."""
        R_mb, p = self._body_from_R(R_cm, t)
        R_ned = self._R_ned_map @ R_mb
        x = np.array([math.atan2(R_ned[1, 0], R_ned[0, 0]), *p])

        def resid(v):
            R_mb_ = self._R_map_ned @ rot_ned(tilt_rad[0], tilt_rad[1], v[0])
            R_cm = (R_mb_ @ self.ext.R_body_cam).T
            C = v[1:] + R_mb_ @ self.ext.t_body_m
            pc = (o - C) @ R_cm.T
            return (pc[:, :2] / pc[:, 2:3] - i).reshape(-1)

        for _ in range(8):
            r0 = resid(x)
            J = np.empty((r0.size, 4))
            for k in range(4):
                dx = np.zeros(4)
                dx[k] = 1e-6
                J[:, k] = (resid(x + dx) - r0) / 1e-6
            step = np.linalg.lstsq(J, -r0, rcond=None)[0]
            x = x + step
            if np.max(np.abs(step)) < 1e-9:
                break
        return self._camera_from_body(x[0], x[1:], tilt_rad)

    def _undistort(self, px):
        """(N, 2) pixels -> (N, 2) normalized: OpenCV's undistortPoints (CameraInfo.undistort_to_normalized),
        compiled (vision/kernels.py) for the models it covers."""
        a = self._undistort_args
        if a is None:
            return self.cam.undistort_to_normalized(px)
        return VK.undistort(np.ascontiguousarray(px, dtype=np.float64), *a)

    def _vehicle_pose(self, R_cm, tvec, t_s, n, ids, err_px, known, pc, img) -> VisionPose:
        R_mb, p_map = self._body_from_R(R_cm, tvec)
        std = VK.position_std(pc, img, R_cm, R_mb, self._t_body, float(self.cam.K[0, 0]), bool(known),
                              float(self.cfg.corner_noise_px), self.cfg.marker_shrink_px_320 * self.cam.width / 320.0)
        # std: kernels.position_std gives the map's (y, x, z) spreads as N, E, D; a ceiling map's
        # axes differ from a floor's only in sign, which a 1-sigma figure does not carry.
        return VisionPose(t_s, p_map, R_mb, self._R_ned_map @ p_map + self._o_ned, self._R_ned_map @ R_mb, n, ids,
                          err_px, std, known)
