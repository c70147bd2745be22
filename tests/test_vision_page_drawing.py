"""What the camera page draws on a frame rendered from the shipped map by the synthetic camera and
decoded by OpenCV's detector: every marker in view outlined (while tracking too), labels inside
the image, no id hidden behind another marker's reason."""

from dataclasses import replace

import numpy as np
import pytest

from clover_stsmc.vision import page as P
from clover_stsmc.vision.camera import clover_camera
from clover_stsmc.vision.capture import Frame
from clover_stsmc.vision.estimator import PoseEstimator, make_detector
from clover_stsmc.vision.maps import MarkerMap, load_map, rot_zyx
from sitl.camera import SyntheticCamera
from tests.test_vision_page import near, outline_share

CMIT = load_map("cmit")
CAM = clover_camera(320, 240)
# Where the dry run hovers (2 m over the map's middle), a little tilted: the tracking detector's
# one threshold window misses two of the fifteen markers in view here.
HOVER_NED, HOVER_R = np.array([4.5, 4.5, -2.0]), rot_zyx(0.0, 0.1, -0.05)
OUTLINE_COLOURS = (P.USED_BGR, P.REJECTED_BGR, P.REFUSED_BGR, getattr(P, "MISSED_BGR", (255, 0, 255)))


@pytest.fixture(scope="module")
def hover_frame():
    return SyntheticCamera(CMIT, CAM).render(HOVER_NED, HOVER_R)


def drawn(img, pose, est):
    page = P.LivePage()
    page.offer(Frame(img, 0.025, 1), pose, est)
    view = page.latest()[1]
    rec = page.record()
    return P.annotate(view, rec), rec


def test_every_marker_in_view_is_outlined_while_tracking(hover_frame):
    est = PoseEstimator(CMIT, CAM)
    assert est.estimate(hover_frame, 0.0) is not None
    pose = est.estimate(hover_frame, 0.025)  # tracking: one threshold window from the last height
    assert pose is not None
    corners, ids = est.detect(hover_frame, make_detector(CAM.width, CMIT.dictionary))  # the full detector
    missed = sorted(set(ids.tolist()) - set(est.detections.ids.tolist()))
    assert missed, "the tracking detector saw every marker: the frame no longer shows what it is for"
    img, rec = drawn(hover_frame, pose, est)
    frame = img[:480]
    for c, i in zip(corners, ids):
        share = max(outline_share(frame, c, colour) for colour in OUTLINE_COLOURS)
        assert share >= 0.9, (int(i), share, missed)
    # what the pose did not use is not drawn as used: the missed ones have their own colour
    for c, i in zip(corners, ids):
        if int(i) in missed:
            assert outline_share(frame, c, P.USED_BGR) < 0.5 and outline_share(frame, c, OUTLINE_COLOURS[3]) >= 0.9
    # and the JSON still lists what the estimator saw, as it did
    assert sorted(m["id"] for m in rec["markers"]) == sorted(est.detections.ids.tolist())


def test_an_outlier_at_the_right_edge_keeps_its_label_inside_and_no_id_is_covered(hover_frame):
    corners, ids = PoseEstimator(CMIT, CAM).detect(hover_frame)
    # The marker nearest the right edge, whose reason, written from its left side, would run off the frame.
    right = int(np.argmax(corners[:, :, 0].min(axis=1)))
    assert 200 < corners[right, :, 0].min() and corners[right, :, 0].max() < 310
    # ... placed 5 cm off in the map: a reprint in the wrong place, an outlier to the rest.
    moved = MarkerMap(tuple(replace(m, xyz_m=(m.xyz_m[0] + 0.05, *m.xyz_m[1:])) if m.id == ids[right] else m
                            for m in CMIT.markers), CMIT.dictionary, "moved.yaml")
    est = PoseEstimator(moved, CAM)
    pose = est.estimate(hover_frame, 0.0)
    assert pose is not None and est.detections.reasons[right].startswith("outlier"), est.detections.reasons
    img, rec = drawn(hover_frame, pose, est)
    h, w = 480, 640
    frame = img[:h]
    assert near(frame, OUTLINE_COLOURS[3], 40).sum() == 0  # detected in full: nothing missed
    # The red label's text stops before the frame's edge (it used to run off it, cut mid-word).
    y_lo = int((corners[right, :, 1].min() + 0.5) * 2) - 20
    y_hi = int((corners[right, :, 1].max() + 0.5) * 2) + 30
    edge = near(frame[max(y_lo, 0):y_hi, w - 3:], P.REJECTED_BGR, 90)
    assert not edge.any(), "the outlier's label runs off the right edge"
    # Every label's box lies inside the frame and no reason covers an id.
    s, one = 2, 4
    markers = rec["markers"]
    outlines = [np.rint(((np.asarray(m["corners_px"]) + 0.5) * s - 0.5) * one).astype(np.int32) for m in markers]
    placed = P.labels(markers, [P.REJECTED_BGR] * len(markers), outlines, w, h, 2, one)
    assert [lab.text for lab in placed if lab.kind == "reason"] == [m["reason"] for m in markers if m["reason"]]
    for lab in placed:
        x0, y0, x1, y1 = lab.box
        assert 0 <= x0 <= x1 <= w - 1 and 0 <= y0 <= y1 <= h - 1, lab
    id_boxes = [lab.box for lab in placed if lab.kind == "id"]
    for lab in placed:
        if lab.kind == "reason":
            assert all(P._overlap(lab.box, b) == 0 for b in id_boxes), lab
    # the outlier's reason is there to read, in red, inside its box
    reason = next(lab for lab in placed if lab.kind == "reason")
    x0, y0, x1, y1 = reason.box
    assert near(frame[y0:y1 + 1, x0:x1 + 1], P.REJECTED_BGR, 90).sum() > 50
