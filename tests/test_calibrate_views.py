"""`clover-stsmc calibrate` on sets of views that cannot calibrate a camera, or only loosely: copies
of one view, too few images, an image without the board. OpenCV's four tutorial photos (640x480,
5 x 7 ChArUco board, DICT_6X6_250) and copies of them made here."""

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from clover_stsmc.cli import main
from clover_stsmc.vision.calibrate import calibrate, load_folder

PHOTOS = Path(__file__).parent / "data" / "opencv_charuco"
NAMES = ["img_00.jpg", "img_01.jpg", "img_02.jpg", "img_03.jpg"]


def folder(tmp_path, files: dict) -> Path:
    """files: name -> a photo's name (copied) or an image (written)."""
    d = tmp_path / "views"
    d.mkdir()
    for name, src in files.items():
        if isinstance(src, str):
            shutil.copy(PHOTOS / src, d / name)
        else:
            cv2.imwrite(str(d / name), src)
    return d


def run(capfd, d, tmp_path):
    out = tmp_path / "cam.yaml"
    code = main(["calibrate", str(d), "--out", str(out)])
    cap = capfd.readouterr()
    return code, cap.out, cap.err, out


def test_copies_of_one_view_are_refused_saying_so(tmp_path, capfd):
    # before: written, fx 164 fy 152 (the truth is about 452) and no word of warning
    d = folder(tmp_path, {f"copy_{k}.jpg": "img_00.jpg" for k in range(4)})
    code, out, err, yaml = run(capfd, d, tmp_path)
    assert code == 2 and not yaml.exists() and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "only 1 distinct view" in lines[0] and "copy_3.jpg" in lines[0], err
    assert "layout" not in err


def test_a_view_taken_twice_is_named_even_when_the_files_differ(tmp_path, capfd):
    again = cv2.imread(str(PHOTOS / "img_02.jpg"))
    again = cv2.imdecode(cv2.imencode(".jpg", again, [cv2.IMWRITE_JPEG_QUALITY, 85])[1], cv2.IMREAD_COLOR)
    d = folder(tmp_path, {"img_00.jpg": "img_00.jpg", "img_01.jpg": "img_01.jpg", "img_02.jpg": "img_02.jpg",
                          "img_02_again.jpg": again})
    assert (d / "img_02.jpg").read_bytes() != (d / "img_02_again.jpg").read_bytes()
    code, out, err, yaml = run(capfd, d, tmp_path)
    assert code == 0 and yaml.exists()  # three distinct views: written, with the warnings
    same = [line for line in err.splitlines() if "same view" in line]
    assert len(same) == 1 and "img_02.jpg and img_02_again.jpg" in same[0], err
    loose = [line for line in err.splitlines() if "intrinsics loose" in line]
    assert len(loose) == 1 and "fx 3" in loose[0], err
    names, images = load_folder(d)
    res = calibrate(images, names=names)
    assert res.same_views == (("img_02.jpg", "img_02_again.jpg"),)
    # three views fitted, the copy once: loose (fx 367 +- 51 here, 457 +- 16 from the four photos)
    assert res.images_used == 3 and [n for n, _ in res.per_image_rms_px] == ["img_00.jpg", "img_01.jpg", "img_02.jpg"]
    assert res.std_px[0] > 0.1 * res.camera.K[0, 0]


def test_a_copy_is_fitted_once_and_leaves_the_intrinsics_as_the_distinct_views_give_them(tmp_path, capfd):
    # fitted twice, the copy pulled the intrinsics toward its view: fx 444.4, cy 289.6 against the
    # four photos' 457.3, 275.6, and a smaller 1-sigma than the views earn
    d = folder(tmp_path, {**{name: name for name in NAMES}, "img_01_copy.jpg": "img_01.jpg"})
    code, out, err, yaml = run(capfd, d, tmp_path)
    assert code == 0 and yaml.exists()
    assert "over 4 of 5 images" in out and "img_01_copy.jpg" not in out, out
    assert "fitted once (img_01.jpg)" in err, err
    names, images = load_folder(d)
    twice = calibrate(images, names=names)
    names, images = load_folder(PHOTOS)
    once = calibrate(images, names=names)
    np.testing.assert_allclose(twice.camera.K, once.camera.K, rtol=1e-9)
    np.testing.assert_allclose(twice.std_px, once.std_px, rtol=1e-9)


def test_the_sigmas_of_the_intrinsics_are_reported():
    names, images = load_folder(PHOTOS)
    res = calibrate(images, names=names)
    sx, sy, scx, scy = res.std_px
    # calibrateCameraExtended on the four photos: fx 457.3 +- 15.8, fy 461.3 +- 15.0, cx 317.2 +- 1.2, cy 275.6 +- 11.4
    assert sx == pytest.approx(15.8, abs=0.2) and sy == pytest.approx(15.0, abs=0.2)
    assert scx == pytest.approx(1.24, abs=0.1) and scy == pytest.approx(11.4, abs=0.2)
    first = res.lines()[0]
    assert "fx 457.29 ± 15.78" in first and "cy 275.61 ± 11.40" in first and "4 of 4 images" in first, first
    assert any("fx 457.3 ± 15.8 px (3.5 % of it)" in w for w in res.warnings), res.warnings
    # rendered views from a known camera, many and varied: tight, and no warning
    from tests.test_vision_calibrate import board_views

    res = calibrate(board_views())
    assert res.warnings == () and res.std_px[0] < 0.01 * res.camera.K[0, 0]


@pytest.mark.parametrize("n", [1, 2, 3])
def test_too_few_images_are_said_to_be_too_few_not_a_wrong_layout(tmp_path, capfd, n):
    d = folder(tmp_path, {name: name for name in NAMES[:n]})
    code, out, err, yaml = run(capfd, d, tmp_path)
    assert code == 2 and not yaml.exists()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "too few images" in lines[0] and f"found in {n} of {n} images" in lines[0], err
    assert "layout" not in err and "--squares-x" not in err


def test_an_image_without_the_board_is_named_and_why(tmp_path, capfd):
    blank = np.full((480, 640), 128, np.uint8)
    covered = cv2.imread(str(PHOTOS / "img_01.jpg"), cv2.IMREAD_GRAYSCALE)
    covered[:, 100:560] = 200  # the board painted over: a photo, but no board in it
    d = folder(tmp_path, {**{name: name for name in NAMES}, "img_04.png": blank, "img_05.png": covered})
    code, out, err, yaml = run(capfd, d, tmp_path)
    assert code == 0 and "4 of 6 images" in out
    for name in ("img_04.png", "img_05.png"):
        said = [line for line in err.splitlines() if name in line]
        assert len(said) == 1 and "left out" in said[0] and "board not found" in said[0], err
    names, images = load_folder(d)
    res = calibrate(images, names=names)
    assert [n for n, _ in res.skipped] == ["img_04.png", "img_05.png"]
    assert "left out: img_04.png (board not found" in "\n".join(res.lines())
