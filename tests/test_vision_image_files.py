"""Hostile image files at the three entry points that read them (`vision --once`, `calibrate`,
`vision --camera FOLDER`): one line naming the file and what is wrong, exit 2, no traceback and
no decoder chatter on stderr. The files are made here; the good ones are OpenCV's tutorial photos."""

import shutil
import struct
import zlib
from pathlib import Path

import pytest

from clover_stsmc.cli import main

PHOTOS = Path(__file__).parent / "data" / "opencv_charuco"
CAMERA_640 = str(Path(__file__).parent.parent / "calibration" / "clover4_640x480.yaml")


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def huge_png(path: Path, w=50000, h=50000) -> Path:
    """A valid-looking PNG of a few dozen bytes whose header claims w x h grey pixels."""
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
                     + _chunk(b"IDAT", zlib.compress(b"\x00" * 10)) + _chunk(b"IEND", b""))
    return path


def truncated_jpeg(path: Path, n=2000) -> Path:
    path.write_bytes((PHOTOS / "img_00.jpg").read_bytes()[:n])
    return path


def cut_jpeg(path: Path) -> Path:
    """A photo cut in its entropy-coded data with its end-of-image marker put back: the markers'
    structure is whole, and only libjpeg finds the data short (it pads the frame with grey)."""
    data = (PHOTOS / "img_00.jpg").read_bytes()
    path.write_bytes(data[:len(data) // 2] + b"\xff\xd9")
    return path


def truncated_png(path: Path) -> Path:
    import cv2

    ok, buf = cv2.imencode(".png", cv2.imread(str(PHOTOS / "img_00.jpg")))
    path.write_bytes(buf.tobytes()[:20000])
    return path


def one_error_line(capfd, *names) -> str:
    cap = capfd.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in cap.err and "cv2.error" not in cap.err, cap.err
    for name in names:
        assert name in lines[0], lines[0]
    return lines[0]


def photo_folder(tmp_path: Path, name: str) -> Path:
    d = tmp_path / name
    d.mkdir()
    for p in sorted(PHOTOS.glob("img_*.jpg")):
        shutil.copy(p, d / p.name)
    return d


HOSTILE = {"huge": (huge_png, "zz.png", ("50000x50000", "too large")),
           "truncated jpeg": (truncated_jpeg, "zz.jpg", ("truncated JPEG", "FFD9")),
           "truncated png": (truncated_png, "zz.png", ("truncated PNG", "IEND")),
           "cut jpeg": (cut_jpeg, "zz.jpg", ("corrupt JPEG", "premature end of data segment"))}


@pytest.mark.parametrize("kind", list(HOSTILE))
def test_once_on_a_hostile_image_is_one_line_exit_2(tmp_path, capfd, kind):
    make, name, words = HOSTILE[kind]
    path = make(tmp_path / name)
    # the right size of calibration: a cut 640x480 photo used to pass as a frame without markers
    assert main(["vision", "--once", str(path), "--map", "cmit", "--camera-info", CAMERA_640]) == 2
    line = one_error_line(capfd, str(path), *words)
    assert "Premature end" not in line and capfd.readouterr().out == ""


@pytest.mark.parametrize("kind", list(HOSTILE))
def test_calibrate_on_a_folder_with_a_hostile_image_names_it(tmp_path, capfd, kind):
    make, name, words = HOSTILE[kind]
    d = photo_folder(tmp_path, "photos")
    make(d / name)
    out = tmp_path / "cam.yaml"
    assert main(["calibrate", str(d), "--out", str(out)]) == 2
    one_error_line(capfd, name, *words)
    assert not out.exists()


@pytest.mark.parametrize("kind", list(HOSTILE))
def test_a_camera_folder_with_a_hostile_image_names_it(tmp_path, capfd, kind):
    make, name, words = HOSTILE[kind]
    d = photo_folder(tmp_path, "frames")
    make(d / name)
    assert main(["vision", "--camera", str(d), "--map", "cmit", "--camera-info", CAMERA_640, "--duration-s", "1",
                 "--quiet"]) == 2
    one_error_line(capfd, name, *words)


def test_once_on_a_directory_says_it_is_one_and_what_to_give(tmp_path, capfd):
    d = photo_folder(tmp_path, "frames")
    assert main(["vision", "--once", str(d), "--map", "cmit"]) == 2
    line = one_error_line(capfd, str(d), "is a directory", "--camera")
    assert "no such file" not in line


def test_the_good_photos_still_read(tmp_path, capfd):
    import json

    assert main(["vision", "--once", str(PHOTOS / "img_01.jpg"), "--map", "cmit", "--camera-info", CAMERA_640]) == 1
    cap = capfd.readouterr()
    assert json.loads(cap.out)["image"].endswith("img_01.jpg") and "error" not in cap.err


def test_a_jpeg_with_libjpegs_harmless_warning_reads_and_the_warning_is_passed_on(tmp_path, capfd):
    # Junk bytes before a restart marker: libjpeg says "extraneous bytes" and decodes the frame
    # whole, as many UVC cameras' frames do; such a frame is read, and libjpeg's line still reaches
    # stderr.
    import os

    import cv2

    from clover_stsmc.vision.capture import read_image

    ok, buf = cv2.imencode(".jpg", cv2.imread(str(PHOTOS / "img_01.jpg")), [cv2.IMWRITE_JPEG_RST_INTERVAL, 4])
    data = buf.tobytes()
    rst = data.find(b"\xff\xd0")
    path = tmp_path / "junk.jpg"
    path.write_bytes(data[:rst] + b"\x12\x34" + data[rst:])
    fds = len(os.listdir("/proc/self/fd"))
    img = read_image(path)
    assert img.shape == (480, 640) and len(os.listdir("/proc/self/fd")) == fds
    assert "extraneous bytes" in capfd.readouterr().err


def test_fd_2_is_given_back_after_a_refused_decode(tmp_path, capfd):
    import os
    import sys

    from clover_stsmc.errors import UserError
    from clover_stsmc.vision.capture import read_image

    fds = len(os.listdir("/proc/self/fd"))
    with pytest.raises(UserError, match="premature end of data segment"):
        read_image(cut_jpeg(tmp_path / "cut.jpg"))
    assert len(os.listdir("/proc/self/fd")) == fds
    os.write(2, b"after the decode\n")
    sys.stderr.write("and through Python\n")
    sys.stderr.flush()
    err = capfd.readouterr().err
    assert "after the decode" in err and "and through Python" in err and "premature" not in err.lower()


def test_off_the_main_thread_the_decoder_is_not_heard(tmp_path):
    # fd 2 is the whole process's: a thread (a capture or the node's) decodes as it is rather than
    # hold everyone's stderr; the files a flight reads were heard on the main thread when opened.
    import threading

    from clover_stsmc.vision.capture import read_image

    path = cut_jpeg(tmp_path / "cut.jpg")
    got = {}
    t = threading.Thread(target=lambda: got.setdefault("img", read_image(path)))
    t.start()
    t.join()
    assert got["img"].shape == (480, 640)
