"""The live camera page: `clover-stsmc vision` on frames rendered from the shipped map and decoded
by OpenCV's detector, and `fly --http` against the simulated PX4's camera; fetched over real HTTP
(urllib: the JSON, an MJPEG part) and shown in a real headless Chromium (Debian's), whose
screenshot must show the markers' outlines where the detector found them and the pose."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

import cv2
import numpy as np
import pytest

from clover_stsmc.node.run import free_tcp_port
from clover_stsmc.vision.camera import clover_camera
from clover_stsmc.vision.maps import load_map, rot_zyx
from clover_stsmc.vision.page import AXIS_BGR, REJECTED_BGR, USED_BGR, LivePage
from sitl.camera import CameraConfig, SyntheticCamera

CLI = [sys.executable, "-m", "clover_stsmc"]
CMIT = load_map("cmit")
GHOST = 200  # an id the map does not have, printed in the gaps beside its markers
# Near the map's corner, so its origin and axes are in view; yawed, and a little tilted.
TRUTH_NED = np.array([0.6, 0.6, -1.6])
TRUTH_R = rot_zyx(0.3, 0.03, -0.02)
CHROMIUM = "/usr/bin/chromium"


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    d = tmp_path_factory.mktemp("frames")
    cam = SyntheticCamera(CMIT, clover_camera(320, 240), cfg=CameraConfig(ghost_ids=(GHOST,)))
    cv2.imwrite(str(d / "f0.png"), cam.render(TRUTH_NED, TRUTH_R))
    bare = tmp_path_factory.mktemp("bare")
    cv2.imwrite(str(bare / "off-map.png"), cam.render([40.0, 40.0, -1.5], np.eye(3)))  # bare floor
    return d, bare / "off-map.png"


def get(url, timeout=5.0) -> bytes:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return r.read()


def wait_pose(url, proc, timeout_s, until=lambda pose: True) -> dict:
    deadline = time.monotonic() + timeout_s
    rec = None
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"exited {proc.returncode}: {proc.stderr.read()}"
        try:
            rec = json.loads(get(url + "pose.json"))
            if rec["pose"] is not None and rec["frame_rate_hz"] and until(rec["pose"]):
                return rec
        except OSError:
            pass
        time.sleep(0.2)
    raise AssertionError(f"no pose on the page within {timeout_s} s: {rec}")


def mjpeg_part(url) -> tuple[str, np.ndarray]:
    """The stream's content type and its first JPEG part, decoded."""
    with urllib.request.urlopen(url + "stream.mjpg", timeout=10) as r:
        ctype = r.headers["Content-Type"]
        boundary = re.search(r"boundary=(\S+)", ctype).group(1).encode()
        assert r.readline().strip() == b"--" + boundary
        headers = {}
        while (line := r.readline().strip()):
            k, v = line.decode().split(":", 1)
            headers[k.strip().lower()] = v.strip()
        assert headers["content-type"] == "image/jpeg"
        data = r.read(int(headers["content-length"]))
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None, "the MJPEG part is not a JPEG"
    return ctype, img


def chromium(*args, timeout=90) -> subprocess.CompletedProcess:
    if not os.path.exists(CHROMIUM):
        pytest.fail(f"{CHROMIUM} is missing: `apt-get update && apt-get install -y chromium` "
                    f"(.ci/run installs it when missing)")
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                               "--no-first-run", "--disable-background-networking", "--disable-component-update",
                               "--disable-sync", f"--user-data-dir={profile}", "--virtual-time-budget=3000",
                               *args], capture_output=True, text=True, timeout=timeout)


def screenshot(url, path, size="800,600") -> np.ndarray:
    # The MJPEG page never finishes loading: the virtual time budget lets the screenshot return.
    r = chromium(f"--screenshot={path}", f"--window-size={size}", url)
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"chromium wrote no screenshot: {r.stderr[-500:]}"
    return img


def dom(url) -> str:
    r = chromium("--dump-dom", url)
    assert "<pre" in r.stdout, r.stderr[-500:]
    return r.stdout


def near(img, bgr, tol=70) -> np.ndarray:
    """Pixels within tol of a colour in every channel."""
    return np.all(np.abs(img.astype(int) - np.array(bgr)) <= tol, axis=2)


def edge_points(corners_px, scale=2):
    """Points along a marker's outline in the page's enlarged frame (OpenCV's pixel centres)."""
    c = (np.asarray(corners_px) + 0.5) * scale - 0.5
    for k in range(4):
        a, b = c[k], c[(k + 1) % 4]
        for f in (0.3, 0.5, 0.7):
            yield np.rint(a + f * (b - a)).astype(int)


def outline_share(img, corners_px, bgr) -> float:
    """Of the points along the outline, the share with the colour within 2 px."""
    mask = near(img, bgr)
    hits = [mask[max(y - 2, 0):y + 3, max(x - 2, 0):x + 3].any() for x, y in edge_points(corners_px)]
    return float(np.mean(hits))


@pytest.fixture(scope="module")
def page(frames):
    proc = subprocess.Popen([*CLI, "vision", "--camera", str(frames[0]), "--map", "cmit", "--http", "127.0.0.1:0",
                             "--duration-s", "600", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        line = proc.stdout.readline()
        m = re.match(r"camera page: (http://127\.0\.0\.1:\d+/)", line)
        assert m, (line, proc.stderr.read() if proc.poll() is not None else "")
        url = m.group(1)
        yield url, wait_pose(url, proc, 60), proc
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_the_json_pose_is_the_truth_and_says_which_markers_were_left_out_and_why(page):
    url, rec, _ = page
    p = rec["pose"]
    assert np.linalg.norm(np.array(p["pos_ned_m"]) - TRUTH_NED) < 0.03, p
    assert abs(p["rpy_ned_deg"][2] - np.degrees(0.3)) < 1.0
    assert all(0 < s < 0.02 for s in p["pos_std_m"])
    used = [m for m in rec["markers"] if m["status"] == "used"]
    ghosts = [m for m in rec["markers"] if m["id"] == GHOST]
    assert len(used) >= 4 and sorted(m["id"] for m in used) == sorted(p["ids"])
    assert ghosts and all(m["status"] == "rejected" and m["reason"] == "not in the map" for m in ghosts)
    assert rec["frame_rate_hz"] > 5 and rec["pose_rate_hz"] > 5  # a folder replays at 40 fps


def test_the_mjpeg_stream_shows_the_outlines_where_the_detector_found_the_markers(page):
    url, rec, _ = page
    ctype, img = mjpeg_part(url)
    assert ctype.startswith("multipart/x-mixed-replace")
    assert img.shape[1] == 640 and img.shape[0] > 480  # the 320x240 frame doubled, the pose strip below
    for m in rec["markers"]:
        colour = USED_BGR if m["status"] == "used" else REJECTED_BGR
        assert outline_share(img, m["corners_px"], colour) >= 0.9, m
    # The rendered floor is grey: blue is only the map's z axis, at its origin in view.
    assert near(img[:480], AXIS_BGR[2], 60).sum() > 20
    # The pose strip: dark, with light text.
    strip = img[480:]
    assert np.median(strip) < 60 and (strip > 200).all(axis=2).sum() > 200


def test_a_headless_chromium_shows_the_page_with_the_outlines_and_the_pose(page, tmp_path):
    url, rec, _ = page
    shot = screenshot(url, tmp_path / "page.png")
    for m in rec["markers"]:
        colour = USED_BGR if m["status"] == "used" else REJECTED_BGR
        assert outline_share(shot, m["corners_px"], colour) >= 0.9, m
    # The page that refreshes single JPEGs instead (for a viewer that does not play MJPEG).
    still = screenshot(url + "still", tmp_path / "still.png")
    for m in rec["markers"]:
        colour = USED_BGR if m["status"] == "used" else REJECTED_BGR
        assert outline_share(still, m["corners_px"], colour) >= 0.9, m
    text = dom(url)
    n, e, d = rec["pose"]["pos_ned_m"]
    assert f"NED {n:+.3f} {e:+.3f} {d:+.3f} m" in text, text[:2000]
    assert "sigma " in text and "frames/s" in text


def test_once_prints_the_pose_of_one_image_as_json(frames):
    r = subprocess.run([*CLI, "vision", "--once", str(frames[0] / "f0.png"), "--map", "cmit"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    rec = json.loads(r.stdout)
    assert np.linalg.norm(np.array(rec["pose"]["pos_ned_m"]) - TRUTH_NED) < 0.03
    assert rec["reason"] is None and any(m["reason"] == "not in the map" for m in rec["markers"])
    r = subprocess.run([*CLI, "vision", "--once", str(frames[1]), "--map", "cmit"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 1, r.stderr
    rec = json.loads(r.stdout)
    assert rec["pose"] is None and rec["reason"] == "no map markers in view"


def test_once_on_a_refused_frame_says_why_and_which_markers_it_kept(frames, tmp_path):
    # A map of one marker of the floor's: the rest are not in it, and one marker cannot acquire.
    from clover_stsmc.vision.maps import MarkerMap, save_map

    r = subprocess.run([*CLI, "vision", "--once", str(frames[0] / "f0.png"), "--map", "cmit"], capture_output=True,
                       text=True, timeout=60)
    first = json.loads(r.stdout)["pose"]["ids"][0]
    one = tmp_path / "one.yaml"
    save_map(MarkerMap(tuple(m for m in CMIT.markers if m.id == first), CMIT.dictionary), one)
    r = subprocess.run([*CLI, "vision", "--once", str(frames[0] / "f0.png"), "--map", str(one)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1, r.stderr
    rec = json.loads(r.stdout)
    assert rec["pose"] is None and rec["reason"].startswith("acquiring needs 2 markers")
    kept = [m for m in rec["markers"] if m["status"] == "refused"]
    assert [m["id"] for m in kept] == [first] and kept[0]["reason"] == ""
    others = [m for m in rec["markers"] if m["id"] != first]
    assert others and all(m["status"] == "rejected" and m["reason"] == "not in the map" for m in others)


@pytest.mark.parametrize("kind", ["missing", "not an image"])
def test_once_on_a_bad_image_says_so_in_one_line_exit_2(tmp_path, kind):
    path = tmp_path / "frame.png"
    if kind == "not an image":
        path.write_text("not a picture\n")
    r = subprocess.run([*CLI, "vision", "--once", str(path), "--map", "cmit"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and "Traceback" not in r.stderr, r.stderr


def test_a_viewer_that_is_drawing_never_holds_up_the_frame_handoff():
    from clover_stsmc.vision.capture import Frame

    class Est:  # what offer() reads of a PoseEstimator
        detections, cam, ext = None, clover_camera(), None

        class stats:
            last_reason, frames, poses = "no map markers in view", 1, 0

    page = LivePage()
    page._draw_lock.acquire()  # a viewer in the middle of drawing and encoding (the HTTP thread's work)
    done = threading.Event()

    def loop():
        for k in range(100):
            page.offer(Frame(np.zeros((240, 320), np.uint8), 0.025 * k, k), None, Est)
        done.set()

    threading.Thread(target=loop, daemon=True).start()
    try:
        assert done.wait(10.0), "offer() waited for the drawing"
    finally:
        page._draw_lock.release()
    assert page.record()["frames"] == 1 and page.latest()[0] == 100
    assert page.record()["frame_rate_hz"] == pytest.approx(40.0)


def test_fly_serves_the_page_against_the_simulated_camera_and_chromium_shows_it(tmp_path):
    port = free_tcp_port()
    url = f"http://127.0.0.1:{port}/"
    # At half speed on the simulator's clock: a headless Chromium starting beside a real-time camera flight on
    # two loaded cores starved the pose for 1 s (a handover, as it should be); the page is under test here, not
    # the machine's headroom.
    proc = subprocess.Popen([*CLI, "fly", "--sitl", "--speed", "0.5", "--map", "cmit", "--trajectory", "hover",
                             "--duration-s", "10", "--http", f"127.0.0.1:{port}", "--quiet", "--log", str(tmp_path / "f.csv")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        rec = wait_pose(url, proc, 180, until=lambda pose: abs(pose["pos_ned_m"][2] + 2.0) < 0.1)  # climbed
        # Over the map's middle, where the dry run takes off and hovers.
        assert np.linalg.norm(np.array(rec["pose"]["pos_ned_m"][:2]) - [4.5, 4.5]) < 0.15, rec["pose"]
        text = dom(url)  # while it hovers: chromium takes seconds on a loaded machine
        shot = screenshot(url, tmp_path / "fly.png")
        _, img = mjpeg_part(url)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "flight: DONE" in out
    for picture in (shot[:480, :640], img[:480]):
        assert near(picture, USED_BGR, 60).sum() > 1500  # the outlines of a few markers, 2-3 px wide
    assert re.search(r"NED \+4\.\d{3} \+4\.\d{3} -\d\.\d{3} m  yaw", text), text[:2000]
