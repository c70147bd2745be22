"""The vision faults a new user met on real photographs, each on frames
rendered from a real map and decoded by OpenCV's detector."""

import dataclasses
import logging
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from clover_stsmc.cli import build_parser, main
from clover_stsmc.config import VisionConfig
from clover_stsmc.errors import ConfigError, UserError
from clover_stsmc.vision.camera import clover_camera
from clover_stsmc.vision.capture import open_capture
from clover_stsmc.vision.estimator import ENU_NED, EstimatorConfig, PoseEstimator
from clover_stsmc.vision.maps import Marker, MarkerMap, load_map, rot_zyx, save_map
from sitl.camera import CameraConfig, SyntheticCamera
from sitl_helpers import free_udp_port

CMIT = load_map("cmit")
CAM = clover_camera(320, 240)


def views(n, seed, alt=(1.0, 2.5), tilt=0.15, xy=(2, 7)):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        p = np.array([rng.uniform(*xy), rng.uniform(*xy), -rng.uniform(*alt)])
        yield p, rot_zyx(rng.uniform(-math.pi, math.pi), rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt))


# ---------------------------------------------------------------------------------- consensus
def mirrored_in_y(m: MarkerMap) -> MarkerMap:
    lo, hi = m.bounds_m()
    return MarkerMap(tuple(replace(mk, xyz_m=(mk.xyz_m[0], lo[1] + hi[1] - mk.xyz_m[1], mk.xyz_m[2]))
                           for mk in m.markers), m.dictionary, "mirrored.yaml")


def test_a_plausible_but_wrong_map_is_refused_and_says_why():
    # The board mirrored in y (genmap's first id at the bottom instead of the top): each marker
    # is fine alone, most of the ones in view disagree with each other.
    wrong = mirrored_in_y(CMIT)
    sc = SyntheticCamera(CMIT, CAM)
    accepted, refused_many = 0, 0
    for k, (p, R) in enumerate(views(40, seed=3)):
        est = PoseEstimator(wrong, CAM)
        img = sc.render(p, R)
        seen = sum(wrong.index(i) is not None for i in est.detect(img)[1])
        v = est.estimate(img, float(k))
        if v is not None:
            accepted += 1
            # what gets through is what one row alone cannot tell apart from its mirror
            assert v.n_markers * 2 >= seen
        elif seen > 3:
            refused_many += est.stats.rejected_consensus
    assert refused_many >= 30 and accepted <= 6
    est = PoseEstimator(wrong, CAM)
    est.estimate(sc.render(np.array([4.5, 4.0, -1.5]), np.eye(3)), 0.0)
    assert any("disagree" in r and "map" in r for r in est.stats.reasons), est.stats.reasons
    # the right map still flies every one of those frames
    right = PoseEstimator(CMIT, CAM)
    for k, (p, R) in enumerate(views(40, seed=3)):
        right.last = None
        assert right.estimate(sc.render(p, R), float(k)) is not None, right.stats.reasons
    assert right.stats.rejected_consensus == 0


_FRAME = []


def frame():
    if not _FRAME:  # one render: building the floor texture is most of a SyntheticCamera's cost
        _FRAME.append(SyntheticCamera(CMIT, CAM).render([4.5, 4.0, -1.5], np.eye(3)))
    return _FRAME[0].copy()


# ---------------------------------------------------------------------------------- frame size
def test_the_frame_size_error_names_the_real_setting():
    est = PoseEstimator(CMIT, clover_camera(640, 480))
    with pytest.raises(ConfigError) as exc:
        est.estimate(frame(), 0.0)
    msg = str(exc.value)
    assert "--rescale" not in msg and "vision.rescale_camera_info" in msg
    assert "rescale_camera_info" in {f.name for f in dataclasses.fields(VisionConfig)}
    assert "--rescale" not in build_parser().format_help()


# ---------------------------------------------------------------------------------- bad images
def test_unreadable_and_odd_images_get_a_clear_error_or_are_converted():
    est = PoseEstimator(CMIT, CAM)
    with pytest.raises(UserError, match="cv2.imread"):
        est.estimate(None, 0.0)
    ref = PoseEstimator(CMIT, CAM).estimate(frame(), 0.0)
    # unambiguous: 16-bit full range and float in [0, 1] are scaled to 8 bits
    for img in (frame().astype(np.uint16) * 257, frame().astype(np.float32) / 255.0,
                frame().astype(np.float64) / 255.0, cv2.cvtColor(frame(), cv2.COLOR_GRAY2BGRA)):
        est = PoseEstimator(CMIT, CAM)
        v = est.estimate(img, 0.0)
        assert v is not None and np.linalg.norm(v.pos_ned_m - ref.pos_ned_m) < 0.003, img.dtype
    # ambiguous or meaningless: said so in one line
    for img, what in ((frame().astype(np.float32), "float"), (frame().astype(np.int32), "int32"),
                      (np.zeros((0, 320), np.uint8), "empty"), (np.zeros((240, 320, 2), np.uint8), "channels"),
                      ("frame.png", "array")):
        with pytest.raises(UserError, match=what) as exc:
            PoseEstimator(CMIT, CAM).estimate(img, 0.0)
        assert "\n" not in str(exc.value)


def test_a_bad_image_in_a_camera_folder_is_one_line_exit_2(tmp_path):
    good = frame()
    for k in range(3):
        cv2.imwrite(str(tmp_path / f"{k:03d}.png"), good)
    (tmp_path / "003.png").write_bytes(b"not a png")
    with pytest.raises(UserError, match="003.png"):
        open_capture(str(tmp_path), clock=None)
    (tmp_path / "003.png").unlink()
    cv2.imwrite(str(tmp_path / "004.png"), cv2.resize(good, (640, 480)))
    with pytest.raises(UserError, match="004.png.*640x480"):
        open_capture(str(tmp_path), clock=None)
    (tmp_path / "004.png").unlink()
    assert open_capture(str(tmp_path), clock=None).frame_size == (320, 240)
    # the whole command, as the user ran it: no autopilot needed to refuse the folder
    bad = tmp_path / "bad"
    bad.mkdir()
    cv2.imwrite(str(bad / "000.png"), good)
    (bad / "001.png").write_bytes(b"\x89PNG truncated")
    r = subprocess.run([sys.executable, "-m", "clover_stsmc", "fly", "--map", "cmit", "--camera", str(bad),
                        "--connection", f"udpin:127.0.0.1:{free_udp_port()}", "--log", str(tmp_path / "f.csv")],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    said = [line for line in r.stderr.splitlines() if "error" in line]  # a status line may precede it
    assert len(said) == 1 and "001.png" in said[0] and "internal error" not in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    # frames of another size than the calibration: refused before the flight too
    big = tmp_path / "big"
    big.mkdir()
    cv2.imwrite(str(big / "000.png"), cv2.resize(good, (640, 480)))
    r = subprocess.run([sys.executable, "-m", "clover_stsmc", "fly", "--map", "cmit", "--camera", str(big),
                        "--connection", f"udpin:127.0.0.1:{free_udp_port()}", "--log", str(tmp_path / "f.csv")],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    said = [line for line in r.stderr.splitlines() if "error" in line]
    assert r.returncode == 2 and len(said) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "640x480" in said[0] and "vision.rescale_camera_info" in said[0]


# ---------------------------------------------------------------------------------- dictionary
def six_by_six_map(tmp_path):
    m = MarkerMap(tuple(Marker(k, 0.33, ((k % 3) * 1.0, (k // 3) * 1.0, 0.0)) for k in range(9)), "DICT_6X6_250")
    path = tmp_path / "six.txt"
    save_map(m, path)  # a Clover text map: the dictionary is not in the file
    return m, path


def test_a_text_map_takes_its_dictionary_from_the_command_line(tmp_path, capsys):
    m6, path = six_by_six_map(tmp_path)
    assert main(["map", "check", str(path), "--dictionary", "DICT_6X6_250"]) == 0
    assert "DICT_6X6_250" in capsys.readouterr().out
    assert main(["map", "render", str(path), "--dictionary", "DICT_6X6_250", "--out", str(tmp_path / "p.png")]) == 0
    capsys.readouterr()
    assert main(["map", "check", str(path), "--dictionary", "DICT_NOPE"]) == 2
    assert "unknown dictionary" in capsys.readouterr().err
    args = build_parser().parse_args(["fly", "--map", str(path), "--dictionary", "DICT_6X6_250"])
    assert args.dictionary == "DICT_6X6_250"
    assert main(["fly", "--map", str(path), "--dictionary", "DICT_NOPE"]) == 2
    assert "unknown dictionary" in capsys.readouterr().err
    # the flag reaches the estimator the flight builds: a folder of 6x6 frames gives poses
    from clover_stsmc.clock import MonotonicClock
    from clover_stsmc.node.pose import build_aruco_pose

    sc = SyntheticCamera(m6, CAM)
    folder = tmp_path / "frames"
    folder.mkdir()
    for k in range(3):
        cv2.imwrite(str(folder / f"{k}.png"), sc.render([1.0 + 0.01 * k, 1.0, -1.5], np.eye(3)))
    clock = MonotonicClock()
    src = build_aruco_pose(VisionConfig(map=str(path), dictionary="DICT_6X6_250"), None, clock, str(folder))
    got = []
    for k in range(3):
        got += src.poll(clock.now() + k)
    assert got and src.est.map.dictionary == "DICT_6X6_250"


def test_markers_of_another_dictionary_are_warned_once(tmp_path, caplog):
    m6, path = six_by_six_map(tmp_path)
    sc = SyntheticCamera(m6, CAM)
    as_4x4 = load_map(path)  # what happened: the default dictionary, nothing seen
    assert as_4x4.dictionary == "DICT_4X4_250"
    est = PoseEstimator(as_4x4, CAM)
    with caplog.at_level(logging.WARNING, logger="clover_stsmc.vision.estimator"):
        for k in range(60):
            assert est.estimate(sc.render([1.0, 1.0, -1.5], np.eye(3)), 0.025 * k) is None
    warned = [r.getMessage() for r in caplog.records if "DICT_6X6" in r.getMessage()]
    assert len(warned) == 1 and "--dictionary" in warned[0] and "DICT_4X4_250" in warned[0]
    assert est.stats.foreign_dictionary.startswith("DICT_6X6")
    # probing is rate-limited: not every frame pays for the other dictionaries
    assert est.stats.dictionary_probes <= 3
    # and a frame of the map's own markers never probes
    right = PoseEstimator(load_map(path, "DICT_6X6_250"), CAM)
    right.estimate(sc.render([1.0, 1.0, -1.5], np.eye(3)), 0.0)
    assert right.stats.dictionary_probes == 0


# ---------------------------------------------------------------------------------- reasons
def test_reasons_keep_the_whole_reason():
    sc = SyntheticCamera(CMIT, CAM)
    est = PoseEstimator(CMIT, CAM)
    assert est.estimate(sc.render([-30.0, -30.0, -1.5], np.eye(3)), 0.0) is None  # nothing in view
    assert est.estimate(sc.render([4.5, 4.0, -1.5], np.eye(3)), 1.0) is not None
    # a copy of the scene 3 m away, 25 ms later: the track expects no marker there
    est.estimate(sc.render([7.5, 4.0, -1.5], np.eye(3)), 1.025)
    est.solve(np.zeros((2, 4, 2)), np.array([0, 1]), 5.0)  # degenerate corners: no solution
    r = est.stats.reasons
    assert r.get("no map markers in view") == 1, r
    assert r.get("no map marker where the track expects one", 0) + r.get("jump beyond what the vehicle can fly", 0) == 1, r
    assert len([k for k in r if k.startswith("no")]) >= 2 and "no" not in r
    assert est.stats.last_reason == "no consistent solution"


# ---------------------------------------------------------------------------------- calibrate
def test_calibrate_flags_have_help_and_defaults_match_opencvs_tutorial_board():
    p = build_parser()
    cal = p._subparsers._group_actions[0].choices["calibrate"]
    board = {a.dest: a for a in cal._actions if a.dest in ("squares_x", "squares_y", "square_m", "marker_m",
                                                           "dictionary", "model")}
    assert len(board) == 6 and all(a.help and len(a.help) > 10 for a in board.values())
    # OpenCV's ChArUco tutorial board (calibrate_camera_charuco -w=5 -h=7 -sl=0.04 -ml=0.02 -d=10)
    got = {k: board[k].default for k in ("squares_x", "squares_y", "square_m", "marker_m", "dictionary")}
    assert got == {"squares_x": 5, "squares_y": 7, "square_m": 0.04, "marker_m": 0.02, "dictionary": "DICT_6X6_250"}
    from clover_stsmc.vision.calibrate import BoardSpec
    assert (BoardSpec().squares_x, BoardSpec().squares_y, BoardSpec().marker_m, BoardSpec().dictionary) == (
        5, 7, 0.02, "DICT_6X6_250")


def board_images(spec, n=4, seed=0):
    """Views of a printed ChArUco board through the Clover's 640x480 lens model (no distortion)."""
    from tests.test_vision_calibrate import board_views

    return board_views(n, seed, spec)


def test_calibrate_says_whether_the_dictionary_or_the_board_is_wrong(tmp_path, capsys):
    from clover_stsmc.vision.calibrate import BoardSpec

    real = BoardSpec(5, 7, 0.04, 0.02, "DICT_6X6_250")
    for k, v in enumerate(board_images(real)):
        cv2.imwrite(str(tmp_path / f"img_{k:02d}.png"), v)
    out = str(tmp_path / "c.yaml")
    assert main(["calibrate", str(tmp_path), "--out", out, "--dictionary", "DICT_4X4_250"]) == 2
    err = capsys.readouterr().err
    assert "0 of 4" in err and "no DICT_4X4_250 markers" in err and "DICT_6X6" in err and err.count("\n") == 1
    assert main(["calibrate", str(tmp_path), "--out", out, "--squares-x", "8", "--squares-y", "6"]) == 2
    err = capsys.readouterr().err
    assert "0 of 4" in err and "markers were found" in err and "--squares-x" in err and err.count("\n") == 1
    # the tutorial's board is the default: no flag needed
    assert main(["calibrate", str(tmp_path), "--out", out]) == 0


def test_calibrate_size_mismatch_names_the_file(tmp_path, capsys):
    imgs = board_images(__import__("clover_stsmc.vision.calibrate", fromlist=["BoardSpec"]).BoardSpec())
    for k, v in enumerate(imgs):
        cv2.imwrite(str(tmp_path / f"img_{k:02d}.png"), v)
    cv2.imwrite(str(tmp_path / "img_09.png"), cv2.resize(imgs[0], (320, 240)))
    assert main(["calibrate", str(tmp_path), "--out", str(tmp_path / "c.yaml")]) == 2
    err = capsys.readouterr().err
    assert "img_09.png" in err and "320x240" in err and "640x480" in err


def test_nonsense_fits_are_warned_with_the_error_per_image():
    from clover_stsmc.vision.calibrate import fit_warnings
    from clover_stsmc.vision.camera import CameraInfo

    K = np.array([[530.0, 0, 320], [0, 530.0, 240], [0, 0, 1]])
    # what rational_polynomial made of OpenCV's four tutorial photos
    wild = CameraInfo(640, 480, K, np.array([-148.0, 6830.0, 0, 0, 30.0, -147.0, 6700.0, 200.0]), "rational_polynomial")
    w = fit_warnings(wild, [0.4, 0.5, 3.2, 0.45], ["a.jpg", "b.jpg", "c.jpg", "d.jpg"])
    assert any("-148" in s for s in w) and any("c.jpg" in s and "3.2" in s for s in w)
    # an equidistant model that folds before the image's corners cannot be inverted there
    fold = CameraInfo(640, 480, np.array([[250.0, 0, 320], [0, 250.0, 240], [0, 0, 1]]),
                      np.array([-0.3, 0.0, 0.0, 0.0]), "equidistant")
    assert any("corner" in s for s in fit_warnings(fold, [0.3] * 4, list("abcd")))
    # the Clover's own calibration is sound, and so is the fit of a good set of views
    assert fit_warnings(clover_camera(640, 480), [0.3] * 4, list("abcd")) == []
    from clover_stsmc.vision.calibrate import calibrate
    from tests.test_vision_calibrate import board_views

    res = calibrate(board_views())
    assert res.warnings == () and len(res.per_image_rms_px) == res.images_used


def test_calibrate_prints_the_error_per_image(tmp_path, capsys):
    from clover_stsmc.vision.calibrate import BoardSpec

    for k, v in enumerate(board_images(BoardSpec(), n=5, seed=2)):
        cv2.imwrite(str(tmp_path / f"img_{k:02d}.png"), v)
    assert main(["calibrate", str(tmp_path), "--out", str(tmp_path / "c.yaml"), "--model", "rational_polynomial"]) == 0
    out = capsys.readouterr()
    assert "img_00.png" in out.out  # the reprojection error per image, always


# ---------------------------------------------------------------------------------- single marker sigma
def test_the_single_marker_sigma_covers_its_real_error():
    one = MarkerMap((Marker(7, 0.33, (0.0, 0.0, 0.0)),), source="one")
    z = []
    for cfg, seed in ((CameraConfig(), 0), (CameraConfig(noise_std=6.0, blur_sigma_px=1.0), 1)):
        sc = SyntheticCamera(one, CAM, cfg=cfg, seed=seed)
        rng = np.random.default_rng(seed)
        for k in range(60):
            h = rng.uniform(0.6, 2.0)
            p = np.array([rng.uniform(-0.3, 0.3) * h, rng.uniform(-0.3, 0.3) * h, -h])
            r, pt = rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15)
            R = rot_zyx(rng.uniform(-math.pi, math.pi), pt, r)
            for tilt in (None, (r, pt)):
                est = PoseEstimator(one, CAM, cfg=EstimatorConfig(min_markers_acquire=1))
                v = est.estimate(sc.render(p, R), 0.0, tilt)
                if v is not None:
                    z.append(np.abs(v.pos_ned_m - p) / v.pos_std_m)
    z = np.array(z)
    assert len(z) > 200
    within1, within3 = (z <= 1).mean(), (z <= 3).mean()
    # a Gaussian's 68 % and 99.7 %: measured 80 % (x, y 90 %, the distance 60 %) and 99.9 %; it
    # was 53 % with the distance at 9 %, the residual of one square saying nothing of its size
    assert 0.6 <= within1 <= 0.88, within1
    assert within3 >= 0.93, within3
    for axis in range(3):  # and no axis claims far more than it has (z was 3x off)
        assert (z[:, axis] <= 1).mean() >= 0.5, (axis, (z[:, axis] <= 1).mean())


def test_the_full_map_sigma_still_tracks_its_error():
    sc = SyntheticCamera(CMIT, CAM)
    est = PoseEstimator(CMIT, CAM)
    z = []
    for k, (p, R) in enumerate(views(40, seed=8, alt=(1.0, 2.5))):
        est.last = None
        v = est.estimate(sc.render(p, R), float(k))
        z.append(np.abs(v.pos_ned_m - p) / v.pos_std_m)
    z = np.array(z)
    assert 0.5 <= (z <= 1).mean() <= 0.95 and (z <= 3).mean() >= 0.95


# ---------------------------------------------------------------------------------- the real photographs
PHOTOS = Path(__file__).parent / "data" / "opencv_charuco"  # OpenCV's tutorial photos, see SOURCE.md
OPENCV_TO_MAP = np.diag([1.0, -1.0, -1.0])  # OpenCV's board frame (y down, z into it) -> ours (y up, z out)


def tutorial_board():
    """The tutorial board as a marker map, OpenCV's calibration of its camera, and the photos."""
    from clover_stsmc.vision.calibrate import BoardSpec
    from clover_stsmc.vision.camera import CameraInfo

    board = BoardSpec().board()
    markers = []
    for c, i in zip(board.getObjPoints(), board.getIds().reshape(-1)):
        c = np.asarray(c, float).reshape(4, 3) @ OPENCV_TO_MAP
        edge = c[1] - c[0]
        markers.append(Marker(int(i), float(np.linalg.norm(edge)), tuple(c.mean(axis=0)),
                              (math.atan2(edge[1], edge[0]), 0.0, 0.0)))
    fs = cv2.FileStorage(str(PHOTOS / "tutorial_camera_charuco.yml"), cv2.FILE_STORAGE_READ)
    cam = CameraInfo(640, 480, fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat().reshape(-1))
    photos = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted(PHOTOS.glob("img_*.jpg"))]
    return board, MarkerMap(tuple(markers), "DICT_6X6_250", "tutorial-board"), cam, photos


def camera_centre_map(est) -> np.ndarray:
    R_cm, t = est._last_cam
    return -R_cm.T @ t


def opencv_camera_centre(board, cam, gray) -> np.ndarray:
    """OpenCV's own board pose: its ChArUco corners and solvePnP."""
    ch, ch_ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    obj, img = board.matchImagePoints(ch, ch_ids)
    _, rvec, tvec = cv2.solvePnP(obj, img, cam.K, cam.D)
    return OPENCV_TO_MAP @ (-cv2.Rodrigues(rvec)[0].T @ tvec.reshape(3))


def test_real_photos_the_pose_is_opencvs_and_the_mirrored_board_is_refused():
    board, right, cam, photos = tutorial_board()
    assert len(photos) == 4
    wrong = mirrored_in_y(right)
    for gray in photos:
        est = PoseEstimator(right, cam)
        v = est.estimate(gray, 0.0)
        assert v is not None and v.n_markers == 17
        assert np.linalg.norm(camera_centre_map(est) - opencv_camera_centre(board, cam, gray)) < 0.0015
        # before: 14 of 17 dropped as outliers, a pose from the 3 left (0.79 px, claimed sigma 7 mm)
        bad = PoseEstimator(wrong, cam)
        assert bad.estimate(gray, 0.0) is None and bad.stats.rejected_consensus == 1
        assert bad.stats.last_reason.endswith("(3 of 17 agree)")


def test_real_photos_the_single_marker_sigma_covers_its_deviation():
    # Each marker alone against OpenCV's full-board pose: 12-25 mm off (the few IPPE flips far
    # more), where the single-marker path claimed 2-7 mm.
    board, m, cam, photos = tutorial_board()
    z, claimed = [], []
    for gray in photos:
        truth = opencv_camera_centre(board, cam, gray)
        corners, ids = PoseEstimator(m, cam).detect(gray)
        for k in range(len(ids)):
            est = PoseEstimator(m, cam, cfg=EstimatorConfig(min_markers_acquire=1))
            v = est.solve(corners[k:k + 1], ids[k:k + 1], 0.0)
            if v is None:
                continue
            dev_ned = ENU_NED @ (camera_centre_map(est) - truth)
            z.append(np.abs(dev_ned) / v.pos_std_m)
            claimed.append(np.linalg.norm(v.pos_std_m))
    z = np.array(z)
    assert len(z) >= 60
    # measured 85 % within 1 sigma (x 82, y 87, distance 85) and 97 % within 3; before, 20 % and 50 %
    # (the distance 4 %), claiming 5.5 mm (median) for a 19.7 mm deviation
    assert 0.5 <= (z <= 1).mean() <= 0.9 and (z <= 3).mean() >= 0.9, ((z <= 1).mean(), (z <= 3).mean())
    assert np.median(claimed) > 0.012


def test_real_photos_calibrate_and_its_messages(tmp_path, capsys):
    import shutil

    for p in PHOTOS.glob("img_*.jpg"):
        shutil.copy(p, tmp_path / p.name)
    out = str(tmp_path / "cam.yaml")
    assert main(["calibrate", str(tmp_path), "--out", out]) == 0  # the tutorial board is the default
    res = capsys.readouterr()
    assert "4 of 4 images" in res.out and "img_03.jpg" in res.out
    # four views pin fx down to 3.5 % only (OpenCV's own fit of them: 452.5, ours 457.3 +- 15.8): said, nothing else
    said = res.err.strip().splitlines()
    assert len(said) == 1 and "intrinsics loose" in said[0] and "fx 457.3 ± 15.8" in said[0], res.err
    from clover_stsmc.vision.camera import load_camera_info

    K_opencv = tutorial_board()[2].K
    assert np.allclose(load_camera_info(out).K[[0, 1], [0, 1]], K_opencv[[0, 1], [0, 1]], rtol=0.02)
    assert main(["calibrate", str(tmp_path), "--out", out, "--model", "rational_polynomial"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "-147" in err and "img_00.jpg" in err  # k1 -148, k2 6,830
    assert main(["calibrate", str(tmp_path), "--out", out, "--model", "equidistant"]) == 0
    assert "cannot be inverted" in capsys.readouterr().err
    # the defaults before (7 x 5, 30 mm markers, DICT_4X4_250): which of the two is wrong
    assert main(["calibrate", str(tmp_path), "--out", out, "--squares-x", "7", "--squares-y", "5",
                 "--marker-m", "0.03", "--dictionary", "DICT_4X4_250"]) == 2
    assert "give --dictionary DICT_6X6_250" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path), "--out", out, "--squares-x", "7", "--squares-y", "5",
                 "--marker-m", "0.03"]) == 2
    assert "layout does not match --squares-x 7 --squares-y 5" in capsys.readouterr().err
