"""The live camera page: what the Clover's `aruco_detect/debug` image shows, without ROS.

The frame with the markers outlined (used: green; left out: red, with the reason; kept but the
frame refused: orange), their ids, the map's axes at its origin, the pose, its sigma and the
rates; as MJPEG over HTTP (standard library), a plain HTML page around it and the latest pose as
JSON.

Whoever estimates (the `vision` command's loop, or the node's loop during `fly --http`) only
hands the newest frame over (`LivePage.offer`: a few references swapped under a lock); drawing
and JPEG encoding happen on the HTTP threads, once per frame whatever the number of viewers, and
no faster than max_fps, so the control loop never waits for a browser.

Endpoints: /  (the page, MJPEG), /still (the same page refreshing single JPEGs: for a headless
browser's screenshot, since an MJPEG page never finishes loading), /stream.mjpg, /frame.jpg,
/pose.json.
"""

from __future__ import annotations

import html
import json
import logging
import math
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from ..errors import UserError

log = logging.getLogger(__name__)

# BGR. Used markers in the Clover's (and cv2.aruco.drawDetectedMarkers') green, the rest red.
USED_BGR = (0, 255, 0)
REJECTED_BGR = (0, 0, 255)
REFUSED_BGR = (0, 165, 255)  # a marker the pose would have used, in a frame refused whole
MISSED_BGR = (255, 0, 255)  # found by the full detector on the page, not by the estimator's (tracking) one
MISSED_REASON = "not seen while tracking"
AXIS_BGR = ((0, 0, 255), (0, 255, 0), (255, 0, 0))  # x, y, z as cv2.drawFrameAxes
AXIS_LENGTH_M = 0.5
MIN_WIDTH_PX = 640  # small frames are enlarged (whole pixels) so the labels stay legible
BOUNDARY = "clover-stsmc-frame"
RATE_WINDOW_S = 2.0


@dataclass(frozen=True)
class View:
    """One frame as handed over: nothing here is drawn or copied in the estimating thread."""

    image: np.ndarray  # 8-bit grey
    t_s: float
    pose: object  # VisionPose or None
    detections: object  # estimator.Detections or None
    reason: str  # why the frame gave no pose ("" with a pose)
    cam: object  # CameraInfo the frame was solved with
    ext: object  # Extrinsics
    frames: int  # the estimator's count so far
    poses: int
    dictionary: str = ""  # the map's: what the page's own full detector looks for ("": it does not look)
    detector_cfg: object = None  # estimator.DetectorConfig


def _vec(v, nd=4):
    return [round(float(x), nd) for x in np.asarray(v).reshape(-1)]


def pose_json(pose) -> dict | None:
    """A VisionPose as JSON (the fields docs/reference/vision.md lists); angles in degrees at this edge."""
    if pose is None:
        return None
    return {
        "t_s": round(float(pose.t_s), 6),
        "pos_ned_m": _vec(pose.pos_ned_m),
        "pos_map_m": _vec(pose.pos_map_m),
        "rpy_ned_deg": [round(math.degrees(a), 3) for a in pose.rpy_ned_rad],
        "pos_std_m": _vec(pose.pos_std_m, 5),
        "n_markers": int(pose.n_markers),
        "ids": [int(i) for i in pose.ids],
        "reprojection_px": round(float(pose.reprojection_px), 3),
        "known_tilt": bool(pose.known_tilt),
    }


def markers_json(det, pose) -> list:
    if det is None:
        return []
    out = []
    for c, i, why in zip(det.corners_px, det.ids, det.reasons):
        status = "used" if not why and pose is not None else ("refused" if not why else "rejected")
        out.append({"id": int(i), "status": status, "reason": why, "corners_px": [_vec(p, 2) for p in c]})
    return out


def record(view: View | None, rates: tuple = (None, None)) -> dict:
    """What /pose.json (and `vision --once`) says about the latest frame."""
    if view is None:
        return {"pose": None, "reason": "no frame yet", "markers": [], "frames": 0, "poses": 0,
                "frame_rate_hz": None, "pose_rate_hz": None}
    return {"pose": pose_json(view.pose), "reason": view.reason or None,
            "markers": markers_json(view.detections, view.pose), "frame_t_s": round(float(view.t_s), 6),
            "frames": view.frames, "poses": view.poses,
            "frame_rate_hz": None if rates[0] is None else round(rates[0], 2),
            "pose_rate_hz": None if rates[1] is None else round(rates[1], 2)}


def text_lines(rec: dict) -> list[str]:
    """The pose as a person reads it, on the frame and in the page."""
    p = rec["pose"]
    fr, pr = rec.get("frame_rate_hz"), rec.get("pose_rate_hz")
    rate = "rate: " + (f"{fr:.1f} frames/s, {pr:.1f} poses/s" if fr is not None else "-")
    if p is None:
        return [f"no pose: {rec['reason']}", rate]
    n, e, d = p["pos_ned_m"]
    sn, se, sd = (1e3 * s for s in p["pos_std_m"])
    r, pi, y = p["rpy_ned_deg"]
    used = sum(m["status"] == "used" for m in rec["markers"])
    left = len(rec["markers"]) - used
    return [f"NED {n:+.3f} {e:+.3f} {d:+.3f} m  yaw {y:+.1f} deg",
            f"sigma {sn:.1f} {se:.1f} {sd:.1f} mm  roll {r:+.1f} pitch {pi:+.1f}",
            f"{used} markers used, {left} left out, {p['reprojection_px']:.2f} px" + (
                "  known tilt" if p["known_tilt"] else ""),
            rate]


def camera_from_pose(pose, ext):
    """Map -> camera optical frame (R, t) of the pose's camera."""
    R_mc = pose.R_map_body @ ext.R_body_cam
    C = np.asarray(pose.pos_map_m) + pose.R_map_body @ ext.t_body_m
    return R_mc.T, -R_mc.T @ C


_page_detectors: dict = {}
_page_detectors_lock = threading.Lock()


def missed_markers(view: View, markers: list) -> list:
    """Markers the full detector finds in the frame that the estimator's detections lack, as
    markers_json entries (status "missed"). While tracking, the estimator runs one adaptive-threshold
    window sized for the markers' cells at the last height, which misses a few of them (a marker at
    the frame's edge, tilted, or nearer than the rest): visible markers would be left without an
    outline. Run here, on the viewer's thread, never in the estimating loop."""
    if not view.dictionary:
        return []
    from .estimator import DetectorConfig, make_detector

    h, w = view.image.shape[:2]
    cfg = view.detector_cfg or DetectorConfig()
    key = (w, view.dictionary, cfg)
    with _page_detectors_lock:
        det = _page_detectors.get(key)
        if det is None:
            det = _page_detectors[key] = make_detector(w, view.dictionary, cfg)
        corners, ids, _ = det.detectMarkers(view.image)
    if ids is None:
        return []
    have = [(m["id"], np.mean(m["corners_px"], axis=0)) for m in markers]
    out = []
    for c, i in zip(corners, ids.reshape(-1)):
        c = np.asarray(c, float).reshape(4, 2)
        centre = c.mean(axis=0)
        if any(j == int(i) and np.linalg.norm(centre - cj) < 3.0 for j, cj in have):
            continue
        out.append({"id": int(i), "status": "missed", "reason": MISSED_REASON, "corners_px": [_vec(p, 2) for p in c]})
    return out


@dataclass(frozen=True)
class Label:
    text: str
    org: tuple  # cv2.putText's origin (left end of the baseline)
    box: tuple  # (x0, y0, x1, y1) of the dark box behind it, inclusive, inside the image
    scale: float
    thickness: int
    colour: tuple
    kind: str  # "id" or "reason"


def _label_box(text, org, scale, th):
    import cv2

    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, th)
    return (org[0] - 2, org[1] - h - 2, org[0] + w + 2, org[1] + base)


def _inside(text, org, scale, th, width, height):
    """The origin moved so that the label's whole box lies in the image (a label cut at the frame's
    edge is unreadable, and the edge is where misreads and outliers happen)."""
    x0, y0, x1, y1 = _label_box(text, org, scale, th)
    dx = max(0, -x0) - max(0, x1 - (width - 1))
    dy = max(0, -y0) - max(0, y1 - (height - 1))
    org = (org[0] + dx, org[1] + dy)
    return org, _label_box(text, org, scale, th)


def _overlap(a, b) -> int:
    return max(0, min(a[2], b[2]) - max(a[0], b[0]) + 1) * max(0, min(a[3], b[3]) - max(a[1], b[1]) + 1)


def labels(markers: list, colours: list, outlines: list, width: int, height: int, th: int, one: int) -> list:
    """Where each marker's id (its middle) and reason (under it, else above it) go in an image of
    width x height: every box inside the image, and a reason placed where it covers no id (nor an
    earlier reason) if any of its places does. `outlines`: the markers' corners in the image, fixed
    point with `one` units a pixel."""
    import cv2

    out, taken = [], []
    for m, colour, c in zip(markers, colours, outlines):
        cx, cy = (int(v) for v in c.mean(axis=0) / one)
        text = str(m["id"])
        (tw, tht), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, th)
        org, box = _inside(text, (cx - tw // 2, cy + tht // 2), 0.5, th, width, height)
        out.append(Label(text, org, box, 0.5, th, colour, "id"))
        taken.append(box)
    for m, colour, c in zip(markers, colours, outlines):
        if not m["reason"]:
            continue
        x_lo, x_hi = int(c[:, 0].min() / one), int(c[:, 0].max() / one)
        y_lo, y_hi = int(c[:, 1].min() / one), int(c[:, 1].max() / one)
        (tw, _), _ = cv2.getTextSize(m["reason"], cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
        best = None
        for org in ((x_lo, y_hi + 16), (x_hi - tw, y_hi + 16), (x_lo, y_lo - 8), (x_hi - tw, y_lo - 8)):
            org, box = _inside(m["reason"], org, 0.4, 1, width, height)
            cover = sum(_overlap(box, t) for t in taken)
            if best is None or cover < best[0]:
                best = (cover, org, box)
            if cover == 0:
                break
        out.append(Label(m["reason"], best[1], best[2], 0.4, 1, colour, "reason"))
        taken.append(best[2])
    return out


def annotate(view: View, rec: dict) -> np.ndarray:
    """The frame in colour with the markers, the map's axes and the pose drawn on it (BGR)."""
    import cv2

    img = view.image
    h, w = img.shape[:2]
    s = max(1, math.ceil(MIN_WIDTH_PX / w))
    out = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if s > 1:
        out = cv2.resize(out, (w * s, h * s), interpolation=cv2.INTER_NEAREST)
    SH, ONE = 2, 4  # drawing with 2 fractional bits: corners are sub-pixel

    def px(p):  # frame pixel (OpenCV's centre convention) -> the enlarged image, fixed point
        return np.rint(((np.asarray(p, dtype=float) + 0.5) * s - 0.5) * ONE).astype(np.int32)

    font, th = cv2.FONT_HERSHEY_SIMPLEX, max(1, s // 2 + 1)
    if view.pose is not None:
        # The map's axes at its origin, projected through the calibration's own model (a fisheye
        # too, which cv2.drawFrameAxes would project as a pinhole).
        R, t = camera_from_pose(view.pose, view.ext)
        pts = np.array([[0, 0, 0], [AXIS_LENGTH_M, 0, 0], [0, AXIS_LENGTH_M, 0], [0, 0, AXIS_LENGTH_M]]) @ R.T + t
        if np.all(pts[:, 2] > 0.05):
            uv = px(view.cam.project(pts))
            for k in range(3):
                cv2.arrowedLine(out, tuple(uv[0]), tuple(uv[k + 1]), AXIS_BGR[k], 2 * th, cv2.LINE_AA, SH, 0.1)
    markers = rec["markers"] + missed_markers(view, rec["markers"])
    colours = [{"used": USED_BGR, "rejected": REJECTED_BGR, "missed": MISSED_BGR}.get(m["status"], REFUSED_BGR)
               for m in markers]
    outlines = [px(m["corners_px"]) for m in markers]
    # Reasons first and ids over them: an id is never hidden by another marker's reason; the
    # outlines go over every label.
    placed = labels(markers, colours, outlines, out.shape[1], out.shape[0], th, ONE)
    for lab in sorted(placed, key=lambda lab: lab.kind == "id"):
        _label(out, lab)
    for colour, c in zip(colours, outlines):
        cv2.polylines(out, [c.reshape(-1, 1, 2)], True, colour, th + 1, cv2.LINE_AA, SH)
    # The pose in a strip below the frame, not over it: the frame is what is being debugged.
    lines = text_lines(rec)
    strip = np.full((18 * len(lines) + 8, out.shape[1], 3), 24, np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(strip, line, (8, 18 * (k + 1)), font, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return np.vstack([out, strip])


def _label(img, lab: Label):
    """Text in the marker's colour on a dark box, legible on the black marker and the white floor."""
    import cv2

    cv2.rectangle(img, lab.box[:2], lab.box[2:], (0, 0, 0), cv2.FILLED)
    cv2.putText(img, lab.text, lab.org, cv2.FONT_HERSHEY_SIMPLEX, lab.scale, lab.colour, lab.thickness, cv2.LINE_AA)


def _dictionary(est) -> str:
    m = getattr(est, "map", None)
    return getattr(m, "dictionary", "") if m is not None else ""


class LivePage:
    """The latest frame, handed over by the estimating loop and drawn on demand by viewers."""

    def __init__(self, max_fps: float = 15.0, jpeg_quality: int = 80):
        self.max_fps, self.quality = max_fps, jpeg_quality
        self._cond = threading.Condition()
        self._view: View | None = None
        self._seq = 0
        self._times: deque = deque(maxlen=512)  # (t_s, had a pose) of the frames handed over
        self._jpeg = (-1, b"", None)  # (seq, bytes, record) of the last drawing
        self._draw_lock = threading.Lock()
        self.closed = False
        self.url = None

    # ------------------------------------------------------------------ the estimating side
    def offer(self, frame, pose, est) -> None:
        """Hand over a frame and what the estimator made of it. O(1): no copy, no drawing."""
        view = View(frame.image, frame.t_s, pose, est.detections, "" if pose is not None else est.stats.last_reason,
                    est.cam, est.ext, est.stats.frames, est.stats.poses, _dictionary(est),
                    getattr(est, "detector_cfg", None))
        with self._cond:
            self._view = view
            self._seq += 1
            self._times.append((frame.t_s, pose is not None))
            self._cond.notify_all()

    # ------------------------------------------------------------------ the viewers' side
    def _rates(self):
        with self._cond:
            times = list(self._times)
        if len(times) < 2:
            return None, None
        t_end = times[-1][0]
        win = [(t, ok) for t, ok in times if t >= t_end - RATE_WINDOW_S]
        span = win[-1][0] - win[0][0]
        if len(win) < 2 or span <= 0:
            return None, None
        return (len(win) - 1) / span, sum(ok for _, ok in win[1:]) / span

    def latest(self) -> tuple[int, View | None]:
        with self._cond:
            return self._seq, self._view

    def record(self) -> dict:
        return record(self.latest()[1], self._rates())

    def wait_newer(self, seq: int, timeout_s: float) -> int:
        with self._cond:
            self._cond.wait_for(lambda: self._seq != seq or self.closed, timeout=timeout_s)
            return self._seq

    def jpeg(self) -> tuple[int, bytes, dict]:
        """The latest frame drawn and encoded, once per frame whatever the number of viewers."""
        import cv2

        with self._draw_lock:
            seq, view = self.latest()
            if seq == self._jpeg[0]:
                return self._jpeg
            rec = record(view, self._rates())
            if view is None:
                img = np.full((480, 640, 3), 40, np.uint8)
                cv2.putText(img, "waiting for the camera", (20, 240), cv2.FONT_HERSHEY_SIMPLEX, 0.8,
                            (255, 255, 255), 1, cv2.LINE_AA)
            else:
                img = annotate(view, rec)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
            self._jpeg = (seq, buf.tobytes(), rec)
            return self._jpeg

    def close(self):
        with self._cond:
            self.closed = True
            self._cond.notify_all()


PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>clover-stsmc vision</title>
<style>body{{margin:0;background:#222;color:#eee;font:14px monospace}} img{{display:block}}
pre{{margin:4px 8px}} a{{color:#9cf}}</style></head>
<body><img id="frame" src="{src}" alt="camera">
<pre id="pose">{text}</pre>
<script>
const still = {still};
async function tick() {{
  try {{
    const r = await (await fetch("pose.json", {{cache: "no-store"}})).json();
    document.getElementById("pose").textContent = lines(r).join("\\n");
  }} catch (e) {{ document.getElementById("pose").textContent = "no answer from the node"; }}
  if (still) document.getElementById("frame").src = "frame.jpg?" + Date.now();
}}
function f(v, d) {{ return (v >= 0 ? "+" : "") + v.toFixed(d); }}
function lines(r) {{
  const rate = "rate: " + (r.frame_rate_hz == null ? "-" :
    r.frame_rate_hz.toFixed(1) + " frames/s, " + r.pose_rate_hz.toFixed(1) + " poses/s");
  const p = r.pose;
  if (!p) return ["no pose: " + r.reason, rate];
  const used = r.markers.filter(m => m.status == "used").length;
  return ["NED " + p.pos_ned_m.map(v => f(v, 3)).join(" ") + " m  yaw " + f(p.rpy_ned_deg[2], 1) + " deg",
          "sigma " + p.pos_std_m.map(v => (1e3 * v).toFixed(1)).join(" ") + " mm  roll " + f(p.rpy_ned_deg[0], 1)
            + " pitch " + f(p.rpy_ned_deg[1], 1),
          used + " markers used, " + (r.markers.length - used) + " left out, " + p.reprojection_px.toFixed(2) + " px"
            + (p.known_tilt ? "  known tilt" : ""),
          rate];
}}
setInterval(tick, {period_ms});
</script>
<p style="margin:4px 8px"><a href="pose.json">pose.json</a> · <a href="frame.jpg">frame.jpg</a> ·
<a href="{other}">{other_name}</a></p>
</body></html>
"""


def page_html(page: LivePage, still: bool) -> bytes:
    text = "\n".join(text_lines(page.record()))
    return PAGE.format(src="frame.jpg" if still else "stream.mjpg", text=html.escape(text),
                       still="true" if still else "false", period_ms=200 if still else 500,
                       other="./" if still else "still", other_name="MJPEG page" if still else "still page").encode()


class _Handler(BaseHTTPRequestHandler):
    page: LivePage  # set on the subclass made per server
    server_version = "clover-stsmc"

    def log_message(self, fmt, *args):  # a browser polling pose.json is not news
        log.debug("http %s: " + fmt, self.address_string(), *args)

    def _send(self, body: bytes, ctype: str):
        self.send_response(200)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def do_GET(self):  # noqa: N802
        path = self.path.split("?", 1)[0]
        try:
            if path in ("/", "/index.html"):
                self._send(page_html(self.page, False), "text/html; charset=utf-8")
            elif path == "/still":
                self._send(page_html(self.page, True), "text/html; charset=utf-8")
            elif path == "/pose.json":
                self._send(json.dumps(self.page.record()).encode(), "application/json")
            elif path == "/frame.jpg":
                self._send(self.page.jpeg()[1], "image/jpeg")
            elif path == "/stream.mjpg":
                self._stream()
            else:
                self.send_error(404, "not here: try /, /still, /stream.mjpg, /frame.jpg or /pose.json")
        except (BrokenPipeError, ConnectionResetError):
            pass  # the viewer went away

    def _stream(self):
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        page, seq, last = self.page, -1, 0.0
        while not page.closed:
            seq_now = page.wait_newer(seq, 1.0)
            if seq_now == seq and seq != -1:
                continue
            wait = last + 1.0 / page.max_fps - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            seq, data, _ = page.jpeg()
            last = time.monotonic()
            self.wfile.write(f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(data)}\r\n\r\n"
                             .encode() + data + b"\r\n")
            self.wfile.flush()


def parse_address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    try:
        p = int(port)
        assert sep and 0 <= p <= 65535
    except (ValueError, AssertionError):
        raise UserError(f"--http {text!r}: give HOST:PORT, e.g. 0.0.0.0:8080 (all interfaces) or 127.0.0.1:8080")
    return host.strip("[]") or "0.0.0.0", p


class PageServer:
    """The page on a ThreadingHTTPServer in a daemon thread."""

    def __init__(self, address: str, page: LivePage | None = None):
        host, port = parse_address(address)
        self.page = page or LivePage()
        handler = type("Handler", (_Handler,), {"page": self.page})
        try:
            self.httpd = ThreadingHTTPServer((host, port), handler)
        except OSError as exc:
            raise UserError(f"--http {address}: cannot listen there ({exc.strerror}); choose another port")
        self.httpd.daemon_threads = True
        h, p = self.httpd.server_address[:2]
        self.url = self.page.url = f"http://{'127.0.0.1' if h == '0.0.0.0' else h}:{p}/"
        self.thread = threading.Thread(target=self.httpd.serve_forever, name="camera-page", daemon=True)
        self.thread.start()

    def close(self):
        self.page.close()
        self.httpd.shutdown()
        self.httpd.server_close()


_serving: LivePage | None = None


def serving() -> LivePage | None:
    """The page this process serves (`fly --http`), for the node's camera to hand frames to."""
    return _serving


def start(address: str) -> PageServer:
    global _serving
    srv = PageServer(address)
    _serving = srv.page
    return srv


def stop(srv: PageServer) -> None:
    global _serving
    if _serving is srv.page:
        _serving = None
    srv.close()


# ---------------------------------------------------------------------- the `vision` command
def once(vision_cfg, image_path: str) -> int:
    """The pose of one image as one line of JSON: exit 0 with a pose, 1 without (and why)."""
    import cv2
    from pathlib import Path

    from .build import build_estimator
    from .capture import read_image

    p = Path(image_path)
    fix = "--once takes one image (png, jpg); to play a folder of images, give it to --camera" if p.is_dir() else ""
    img = read_image(p, cv2.IMREAD_UNCHANGED, who="--once ", fix=fix)
    est = build_estimator(vision_cfg)
    h, w = img.shape[:2]
    if (w, h) != (est.cam.width, est.cam.height):
        if not vision_cfg.rescale_camera_info:
            est.cam.check_size(w, h)  # the one-line error
        est.set_camera(est.cam.rescaled(w, h))
    pose = est.estimate(img, 0.0)
    view = View(img, 0.0, pose, est.detections, "" if pose is not None else est.stats.last_reason, est.cam, est.ext,
                est.stats.frames, est.stats.poses, _dictionary(est), est.detector_cfg)
    rec = record(view)
    for k in ("frame_rate_hz", "pose_rate_hz", "frames", "poses", "frame_t_s"):
        rec.pop(k)
    rec["image"] = str(p)
    print(json.dumps(rec))
    return 0 if pose is not None else 1


def run(vision_cfg, http: str | None, duration_s: float | None = None, quiet: bool = False) -> int:
    """Frames from the camera through the estimator, to the page and (once a second) stdout."""
    import cv2

    from ..clock import MonotonicClock
    from .build import build_estimator, fit_frame, open_camera
    from .capture import FolderCapture

    # Detection on one thread, as in flight (node/pose.py's ArucoPose): OpenCV's pool bought no time.
    cv2.setNumThreads(1)
    clock = MonotonicClock()
    srv = PageServer(http) if http else None
    capture = None
    try:
        est = build_estimator(vision_cfg)
        capture = open_camera(vision_cfg, clock, est)
        if isinstance(capture, FolderCapture):
            capture.loop = True  # a folder plays again and again on the page
        page = srv.page if srv is not None else LivePage()  # without --http: the lines below
        if srv is not None:
            print(f"camera page: {srv.url} (pose: {srv.url}pose.json)", flush=True)
        t_end = None if duration_s is None else clock.now() + duration_s
        next_print = clock.now() + 1.0
        fitted = False
        while t_end is None or clock.now() < t_end:
            frames = capture.poll(clock.now())
            if frames:
                f = frames[-1]  # the newest: an old frame is worth less than the time it costs
                if not fitted:
                    fit_frame(vision_cfg, est, f.image)
                    fitted = True
                page.offer(f, est.estimate(f.image, f.t_s), est)
            if getattr(capture, "ended", False) and srv is None:
                break
            if not quiet and clock.now() >= next_print:
                next_print += 1.0
                print(" | ".join(text_lines(page.record())), flush=True)
            time.sleep(0.002)
    except KeyboardInterrupt:
        print("", file=sys.stderr)
    finally:
        if capture is not None:
            capture.close()
        if srv is not None:
            srv.close()
    return 0
