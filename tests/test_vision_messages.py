"""What the estimator and `vision --once` say when a frame gives no pose, and what estimate() takes
as its time: on OpenCV's tutorial photos (640x480, 5 x 7 ChArUco board, DICT_6X6_250) and frames
rendered from the shipped map."""

import json
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from clover_stsmc.cli import main
from clover_stsmc.vision.camera import clover_camera
from clover_stsmc.vision.estimator import PoseEstimator
from clover_stsmc.vision.maps import MarkerMap, load_map, save_map
from tests.test_vision_faults import tutorial_board

CLOVER_640 = str(Path(__file__).parent.parent / "calibration" / "clover4_640x480.yaml")


# ---------------------------------------------------------------------------------- consensus suspects
def test_the_wrong_calibration_is_named_as_a_suspect_not_the_map_alone():
    _, right, cam, photos = tutorial_board()
    est = PoseEstimator(right, clover_camera(640, 480))  # the Clover's lens, not the tutorial's camera
    assert est.estimate(photos[0], 0.0) is None and est.stats.rejected_consensus == 1
    why = est.stats.last_reason
    assert "calibration" in why and "camera_info" in why and "640x480" in why and "fx 332" in why, why
    assert "marker length" in why and "0.02 m" in why and "mirrored" in why, why
    assert why.endswith("of 17 agree)"), why
    # with the photos' own camera the same map gives a pose
    assert PoseEstimator(right, cam).estimate(photos[0], 0.0) is not None


def test_a_wrong_marker_length_is_named_as_a_suspect(tmp_path, capfd):
    _, right, cam, photos = tutorial_board()
    longer = MarkerMap(tuple(replace(m, length_m=0.03) for m in right.markers), right.dictionary, "board.yaml")
    est = PoseEstimator(longer, cam)
    assert est.estimate(photos[1], 0.0) is None and est.stats.rejected_consensus == 1
    assert "marker length (0.03 m" in est.stats.last_reason, est.stats.last_reason
    # and in the reason `vision --once` prints, with the calibration it was given
    path = tmp_path / "board.yaml"
    save_map(right, path)
    photo = Path(__file__).parent / "data" / "opencv_charuco" / "img_01.jpg"
    assert main(["vision", "--once", str(photo), "--map", str(path), "--camera-info", CLOVER_640]) == 1
    reason = json.loads(capfd.readouterr().out)["reason"]
    assert "clover4_640x480.yaml" in reason and "fx 332" in reason and "marker length (0.02 m" in reason, reason


# ---------------------------------------------------------------------------------- the dictionary
def test_once_puts_the_dictionary_hint_into_its_reason(tmp_path, capfd):
    from sitl.camera import SyntheticCamera
    from tests.test_vision_faults import six_by_six_map

    m6, path = six_by_six_map(tmp_path)  # a Clover .txt map: DICT_4X4_250 unless told
    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), SyntheticCamera(m6, clover_camera(320, 240)).render([1.0, 1.0, -1.5], np.eye(3)))
    assert main(["vision", "--once", str(frame), "--map", str(path)]) == 1
    cap = capfd.readouterr()
    rec = json.loads(cap.out)
    assert rec["pose"] is None and rec["reason"].startswith("no map markers in view"), rec["reason"]
    assert "DICT_6X6_250" in rec["reason"] and "--dictionary DICT_6X6_250" in rec["reason"], rec["reason"]
    assert main(["vision", "--once", str(frame), "--map", str(path), "--dictionary", "DICT_6X6_250"]) == 0


# ---------------------------------------------------------------------------------- the frame's time
def rendered_frame():
    from sitl.camera import SyntheticCamera

    return SyntheticCamera(load_map("cmit"), clover_camera(320, 240)).render([4.5, 4.0, -1.5], np.eye(3))


def test_estimate_refuses_a_time_that_is_not_a_finite_number_of_seconds():
    img = rendered_frame()
    est = PoseEstimator(load_map("cmit"), clover_camera(320, 240))
    for bad in (math.nan, math.inf, -math.inf, np.float64("nan")):
        with pytest.raises(ValueError, match=r"t_s must be .*seconds, a finite float; got") as exc:
            est.estimate(img, bad)
        assert "\n" not in str(exc.value)
    for bad in ("0", None, b"0", [0.0], True):
        with pytest.raises(TypeError, match=r"t_s must be .*seconds, a finite float; got") as exc:
            est.estimate(img, bad)
        assert type(bad).__name__ in str(exc.value)
    assert est.stats.frames == 0 and est.last is None  # nothing counted, no pose stamped NaN kept
    # numbers of any numeric type are seconds
    for good in (0, 1.5, np.float32(2.0), np.int64(3)):
        pose = est.estimate(img, good)
        assert pose is not None and isinstance(pose.t_s, float) and pose.t_s == float(good)
