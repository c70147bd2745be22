"""Map and calibration files: the shipped ones, round trips, the Clover text format, every validation error."""

import math

import numpy as np
import pytest

from clover_stsmc.cli import main
from clover_stsmc.errors import ConfigError
from clover_stsmc.vision import maps as M
from clover_stsmc.vision.camera import (CALIBRATION_DIR, CameraInfo, Extrinsics, clover_camera, default_extrinsics,
                                        load_camera_info, save_camera_info)


def test_shipped_maps_match_the_clovers():
    cmit = M.load_map("cmit")
    assert len(cmit.markers) == 100 and cmit.dictionary == "DICT_4X4_250"
    first = cmit.markers[cmit.index(0)]
    assert first.xyz_m == (0.0, 9.0, 0.0) and first.length_m == 0.33  # id 0 at (0, 9), as cmit.txt
    assert cmit.markers[cmit.index(99)].xyz_m == (9.0, 0.0, 0.0)
    small = M.load_map("map")
    assert sorted(small.ids) == [1, 2, 3, 4]
    assert M.load_map(M.BUILTIN_DIR / "cmit.txt").markers == cmit.markers


def test_corner_order_is_the_detectors():
    mk = M.Marker(1, 0.2, (1.0, 2.0, 0.0))
    c = mk.corners_map_m()
    assert np.allclose(c[:, :2], [[0.9, 2.1], [1.1, 2.1], [1.1, 1.9], [0.9, 1.9]])
    turned = M.Marker(1, 0.2, (0.0, 0.0, 0.0), (math.pi / 2, 0, 0)).corners_map_m()
    assert np.allclose(turned[0, :2], [-0.1, -0.1])  # top-left turned 90 deg left


def test_text_format_comments_and_defaults(tmp_path):
    p = tmp_path / "m.txt"
    p.write_text("# id length x y z yaw pitch roll\n\n5 0.2 1 2\n6 0.2 3 4 0.5 0.1  # trailing comment\n"
                 "7 0.1 0 0 1 0 1.5707963 0\n")
    m = M.load_map(p)
    assert m.markers[0].xyz_m == (1.0, 2.0, 0.0) and m.markers[0].ypr_rad == (0, 0, 0)
    assert m.markers[1].xyz_m == (3.0, 4.0, 0.5) and m.markers[1].ypr_rad == (0.1, 0, 0)
    assert m.markers[2].ypr_rad[1] == pytest.approx(math.pi / 2)


def test_round_trips(tmp_path):
    m = M.generate_grid(3, 4, 0.2, 0.5, 0.6, first_id=10, origin_m=(1.0, -2.0))
    wall = M.MarkerMap(m.markers + (M.Marker(99, 0.15, (0.0, 0.0, 1.0), (0.3, 1.5707963, 0.0)),))
    for ext in ("yaml", "txt"):
        M.save_map(wall, tmp_path / f"m.{ext}")
        back = M.load_map(tmp_path / f"m.{ext}")
        assert back.markers == wall.markers and back.dictionary == wall.dictionary
    M.save_map(M.load_map(tmp_path / "m.txt"), tmp_path / "c.yaml")
    assert M.load_map(tmp_path / "c.yaml").markers == wall.markers


def test_generate_follows_genmap():
    m = M.generate_grid(2, 3, 0.33, 1.0, first_id=4)
    pos = {mk.id: mk.xyz_m[:2] for mk in m.markers}
    assert pos[4] == (0.0, 1.0) and pos[6] == (2.0, 1.0) and pos[7] == (0.0, 0.0)  # first at the top-left
    b = M.generate_grid(2, 3, 0.33, 1.0, 0.5, first="bottom-left", origin_m=(1.0, 1.0))
    pos = {mk.id: mk.xyz_m[:2] for mk in b.markers}
    assert pos[0] == (1.0, 1.0) and pos[3] == (1.0, 1.5)


@pytest.mark.parametrize("text,line,problem", [
    ("dictionary: DICT_9X9_1\nmarkers: []\n", 1, "unknown dictionary"),
    ("markers:\n  - {id: 250, length_m: 0.3, xyz_m: [0, 0, 0]}\n", 2, "id outside DICT_4X4_250"),
    ("markers:\n  - {id: 1, length_m: 0.3, xyz_m: [0, 0, 0]}\n  - {id: 1, length_m: 0.3, xyz_m: [5, 0, 0]}\n",
     3, "duplicate id (first on line 2)"),
    ("markers:\n  - {id: 1, length_m: 0, xyz_m: [0, 0, 0]}\n", 2, "positive length"),
    ("markers:\n  - {id: 1, length_m: -0.2, xyz_m: [0, 0, 0]}\n", 2, "positive length"),
    ("markers:\n  - {id: 1, length_m: 0.3, xyz_m: [0, 0, 0]}\n  - {id: 2, length_m: 0.3, xyz_m: [0.2, 0.1, 0]}\n",
     3, "overlaps marker 1"),
    ("markers:\n  - {id: 1, length_m: .nan, xyz_m: [0, 0, 0]}\n", 2, "positive length"),
    ("markers:\n  - {id: 1, length_m: 0.3, xyz_m: [0, 0]}\n", 2, "xyz_m"),
    ("markers:\n  - {id: 1, length_m: 0.3, xyz_m: [0, 0, 0], colour: red}\n", 2, "unknown setting"),
    ("markers:\n  - {id: one, length_m: 0.3, xyz_m: [0, 0, 0]}\n", 2, "must be a number"),
    ("markers: 3\n", 1, "must be a list"),
    ("markers: []\n", None, "no markers"),
])
def test_yaml_map_errors_name_file_line_and_field(tmp_path, text, line, problem):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        M.load_map(p)
    msg = str(e.value)
    assert problem in msg and msg.startswith(str(p)) and "\n" not in msg
    if line is not None:
        assert msg.startswith(f"{p}:{line}:")


@pytest.mark.parametrize("text,line,problem", [
    ("1 0.3 0 0\n1 0.3 5 0\n", 2, "duplicate id"),
    ("# c\n300 0.3 0 0\n", 2, "id outside"),
    ("1 0.3 0\n", 1, "expected 'id length x y"),
    ("1 0.3 0 0 0 0 0 0 7\n", 1, "expected 'id length x y"),
    ("1 abc 0 0\n", 1, "not a number"),
    ("1.5 0.3 0 0\n", 1, "whole number"),
    ("1 0 0 0\n", 1, "length must be positive"),
    ("1 0.3 nan 0\n", 1, "finite"),
    ("1 0.3 0 0\n2 0.3 0.1 0\n", 2, "overlaps marker 1"),
])
def test_text_map_errors(tmp_path, text, line, problem):
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        M.load_map(p)
    assert problem in str(e.value) and str(e.value).startswith(f"{p}:{line}:")


def test_markers_on_different_planes_do_not_overlap():
    a = M.Marker(1, 0.3, (0, 0, 0))
    b = M.Marker(2, 0.3, (0, 0, 0.5))  # above it, e.g. on a shelf
    c = M.Marker(3, 0.3, (0, 0, 0.2), (0, math.pi / 2, 0))  # on a wall through it
    assert len(M.validate([a, b, c], [1, 2, 3], "DICT_4X4_250", "x").markers) == 3


def test_calibration_files_are_the_clover_camera():
    for w, h in ((320, 240), (640, 480)):
        cam = load_camera_info(CALIBRATION_DIR / f"clover4_{w}x{h}.yaml")
        ref = clover_camera(w, h)
        assert np.allclose(cam.K, ref.K) and np.allclose(cam.D, ref.D) and cam.model == "plumb_bob"
    small = clover_camera(320, 240)
    assert small.K[0, 0] == pytest.approx(166.24) and small.K[1, 1] == pytest.approx(166.59)
    assert small.K[0, 2] == pytest.approx(160) and small.K[1, 2] == pytest.approx(120)


def test_camera_info_round_trip_and_models(tmp_path):
    for model, D in (("plumb_bob", [0.1, -0.05, 0.001, 0.0005, 0.01]),
                     ("rational_polynomial", [0.21536, -0.11747, -0.000306, -0.000109, -0.004537, 0.57309, -0.12757, -0.02861]),
                     ("equidistant", [0.05, -0.01, 0.002, -0.0005])):
        cam = CameraInfo(640, 480, np.array([[300.0, 0, 321], [0, 301, 239], [0, 0, 1]]), np.array(D), model)
        save_camera_info(cam, tmp_path / f"{model}.yaml")
        back = load_camera_info(tmp_path / f"{model}.yaml")
        assert np.allclose(back.K, cam.K) and np.allclose(back.D, cam.D) and back.model == model
        px = np.array([[5.0, 5.0], [320, 240], [600, 50], [100, 400]])
        n = back.undistort_to_normalized(px)
        assert np.abs(back.project(np.c_[n, np.ones(4)]) - px).max() < 0.01


@pytest.mark.parametrize("patch,problem", [
    ("image_width: 0", "image_width"),
    ("distortion_model: pinhole", "distortion_model"),
    ("distortion_coefficients: {rows: 1, cols: 3, data: [1, 2, 3]}", "coefficients"),
    ("camera_matrix: {rows: 3, cols: 3, data: [1, 2, 3]}", "9 finite numbers"),
    ("camera_matrix: {rows: 3, cols: 3, data: [-1, 0, 1, 0, 1, 1, 0, 0, 1]}", "fx, fy > 0"),
    ("camera_matrix: {rows: 3, cols: 3, data: [100, 0, 900, 0, 100, 1, 0, 0, 1]}", "outside"),
])
def test_camera_info_errors(tmp_path, patch, problem):
    base = (CALIBRATION_DIR / "clover4_320x240.yaml").read_text()
    key = patch.split(":")[0]
    lines = [ln for ln in base.splitlines()]
    out, skip = [], False
    for ln in lines:
        if ln.startswith(key + ":"):
            out.append(patch)
            skip = True
            continue
        if skip and ln.startswith("  "):
            continue
        skip = False
        out.append(ln)
    p = tmp_path / "c.yaml"
    p.write_text("\n".join(out) + "\n")
    with pytest.raises(ConfigError, match=problem):
        load_camera_info(p)


def test_rescaling_needs_the_same_aspect():
    with pytest.raises(ConfigError, match="aspect ratio"):
        clover_camera().rescaled(320, 200)


def test_default_extrinsics_point_the_camera_down_with_the_image_top_forward():
    e = default_extrinsics()
    assert np.allclose(e.R_body_cam @ [0, 0, 1], [0, 0, 1])  # optical z = body down (FRD)
    assert np.allclose(e.R_body_cam @ [0, -1, 0], [1, 0, 0])  # image up = forward
    assert np.allclose(e.t_body_m, [0.05, 0, 0.07])  # 5 cm forward, 7 cm below
    fwd = Extrinsics.from_clover(0.05, 0, -0.07, 0.0, 0.0, math.pi)  # cable forward: yaw +pi/2 from default
    assert np.allclose(fwd.R_body_cam @ [0, -1, 0], [0, -1, 0])  # image up = left


def run_cli(capsys, *argv):
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_map_cli(tmp_path, capsys):
    rc, out, _ = run_cli(capsys, "map", "generate", "--rows", "2", "--cols", "2", "--first-id", "1",
                         "--out", str(tmp_path / "m.txt"))
    assert rc == 0 and (tmp_path / "m.txt").read_text() == (M.BUILTIN_DIR / "map.txt").read_text()
    rc, out, _ = run_cli(capsys, "map", "convert", str(tmp_path / "m.txt"), str(tmp_path / "m.yaml"))
    assert rc == 0 and M.load_map(tmp_path / "m.yaml").markers == M.load_map("map").markers
    rc, out, _ = run_cli(capsys, "map", "check", "cmit")
    assert rc == 0 and "100 markers" in out


@pytest.mark.parametrize("argv,problem", [
    (["map", "generate", "--rows", "2", "--cols", "2", "--length-m", "-1"], "--length-m"),
    (["map", "generate", "--rows", "0", "--cols", "2"], "--rows"),
    (["map", "generate", "--rows", "2", "--cols", "2", "--spacing-m", "0.2"], "overlaps"),
    (["map", "generate", "--rows", "2", "--cols", "2", "--dictionary", "DICT_NOPE"], "unknown dictionary"),
    (["map", "generate", "--rows", "2", "--cols", "2", "--origin-m", "a,b"], "--origin-m"),
    (["map", "render", "cmit", "--dpi", "5"], "--dpi"),
])
def test_map_cli_errors_are_one_line_and_write_nothing(tmp_path, capsys, argv, problem):
    out_file = tmp_path / "out.yaml"
    rc, out, err = run_cli(capsys, *argv, "--out", str(out_file))
    assert rc == 2 and problem in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out_file.exists()


def test_printable_map_is_true_to_scale_and_decodes(tmp_path):
    import cv2
    from PIL import Image

    from clover_stsmc.vision.render_map import render_printable, render_top_view

    m = M.load_map("map")
    dpi = 60.0
    w, h = render_printable(m, tmp_path / "map.png", dpi)
    img = np.array(Image.open(tmp_path / "map.png"))
    assert Image.open(tmp_path / "map.png").info["dpi"][0] == pytest.approx(dpi, rel=1e-3)
    det = cv2.aruco.ArucoDetector(M.get_dictionary(m.dictionary))
    corners, ids, _ = det.detectMarkers(img)
    assert sorted(ids.reshape(-1)) == [1, 2, 3, 4]
    side_px = np.linalg.norm(corners[0][0][0] - corners[0][0][1])
    assert side_px == pytest.approx(0.33 * dpi / 0.0254, abs=1.5)
    render_printable(m, tmp_path / "map.pdf", dpi)
    assert (tmp_path / "map.pdf").read_bytes()[:4] == b"%PDF"
    render_top_view(m, tmp_path / "top.png")
    assert (tmp_path / "top.png").stat().st_size > 1000
