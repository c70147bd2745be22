"""The pose estimator the configuration's vision section describes, for every caller that needs
one (the node's pose source, the camera page, --once), from here so that none of them imports
another's module for it."""

from __future__ import annotations

from ..errors import UserError


def build_estimator(vc):
    """The PoseEstimator the configuration describes: map, calibration, extrinsics, detector,
    where the markers are (floor or ceiling)."""
    from .camera import Extrinsics, clover_camera, load_camera_info
    from .estimator import DetectorConfig, EstimatorConfig, PoseEstimator
    from .maps import load_map

    if vc.map is None:
        raise UserError("--pose aruco needs a marker map: --map aruco.yaml (or a Clover map.txt, or 'cmit')")
    placement = getattr(vc, "placement", "floor")
    ceiling_m = getattr(vc, "ceiling_height_m", None)
    if placement == "ceiling" and ceiling_m is None:
        raise UserError("vision.placement: ceiling needs vision.ceiling_height_m, the ceiling's height above "
                        "the floor in metres")
    marker_map = load_map(vc.map, vc.dictionary)
    cam = load_camera_info(vc.camera_info) if vc.camera_info else clover_camera(vc.width, vc.height)
    return PoseEstimator(marker_map, cam, Extrinsics.from_clover(*vc.extrinsics),
                         DetectorConfig(corner_refinement=vc.corner_refinement),
                         EstimatorConfig(known_tilt=vc.known_tilt, max_reprojection_px=vc.max_reprojection_px,
                                         max_speed_mps=vc.max_speed_mps),
                         placement=placement, ceiling_height_m=ceiling_m or 0.0)


def camera_spec_or_refuse(vc, camera_spec: str | None = None) -> str:
    """The camera a flight on the camera's pose opens, or the one line that says how to name one."""
    spec = camera_spec or vc.camera
    if spec is None:
        raise UserError("--pose aruco needs a camera: --camera /dev/video0 (or gst:..., a folder, a video file)")
    return spec


def open_camera(vc, clock, est, camera_spec: str | None = None):
    """The capture the configuration names, its frame size checked against the calibration's where
    it is known before the first frame (an image folder): refused here in one line, or the
    calibration rescaled (vision.rescale_camera_info)."""
    from .capture import open_capture

    spec = camera_spec_or_refuse(vc, camera_spec)
    cam = est.cam
    capture = open_capture(spec, clock, vc.fps, cam.width, cam.height)
    size = getattr(capture, "frame_size", None)
    if size is not None and size != (cam.width, cam.height):
        try:
            if not vc.rescale_camera_info:
                cam.check_size(*size)
            est.set_camera(cam.rescaled(*size))
        except UserError:
            capture.close()
            raise
    return capture


def fit_frame(vc, est, image) -> None:
    """The first frame's size against the calibration's: the one-line error, or the calibration
    rescaled to it (vision.rescale_camera_info)."""
    h, w = image.shape[:2]
    if (w, h) != (est.cam.width, est.cam.height):
        if not vc.rescale_camera_info:
            est.cam.check_size(w, h)
        est.set_camera(est.cam.rescaled(w, h))
