"""Frame sources, each frame stamped with its capture time on the node's clock.

    /dev/video0 or 0        a V4L2 device through OpenCV (the Pi camera via libcamera's V4L2 layer)
    gst:PIPELINE            a GStreamer pipeline ending in appsink (OpenCV built with GStreamer)
    FILE.mp4 / .avi / ...   a video file, replayed at its frame rate
    FOLDER/                 a folder of images (png, jpg), replayed at --camera-fps
    sitl:HOST:PORT          the simulated autopilot's synthetic camera

Live devices are read in a thread (a blocking read must not stall the control loop); the newest
frame wins and older unread ones are counted as dropped, as on the Clover when detection cannot
keep up.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserError

FRAME_MAGIC = b"CLVF"
FRAME_HEADER = "!4sIHHdd"
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".tif", ".tiff")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# Deflate cannot shrink data more than about 1032:1, so a PNG smaller than its pixels / this is
# missing most of them, whatever its header says.
DEFLATE_MAX_RATIO = 1100


def max_image_pixels() -> int:
    """What OpenCV's decoders accept (CV_IO_MAX_IMAGE_PIXELS, 2^30 unless the environment says)."""
    try:
        return int(os.environ.get("OPENCV_IO_MAX_IMAGE_PIXELS", 1 << 30))
    except ValueError:
        return 1 << 30


def _png_problem(data: bytes) -> str:
    """What is wrong with a PNG's structure ("" if nothing): read from its chunks, before decoding."""
    if len(data) < 33 or data[12:16] != b"IHDR":
        return "truncated PNG (no complete IHDR header)"
    w, h = struct.unpack(">II", data[16:24])
    problem = _size_problem(w, h)
    if problem:
        return problem
    if w * h > DEFLATE_MAX_RATIO * len(data):
        return (f"its header claims {w}x{h} px but {len(data)} bytes cannot hold that many: the file is truncated "
                f"or corrupt")
    pos = 8
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        pos += 12 + length
        if kind == b"IEND":
            return "" if pos <= len(data) else "truncated PNG (its IEND chunk is cut)"
    return f"truncated PNG (no IEND chunk: the file ends after {len(data)} bytes)"


def _jpeg_problem(data: bytes) -> str:
    """What is wrong with a JPEG's structure ("" if nothing), walking its markers to EOI before
    libjpeg sees it: a cut file decodes to a grey-padded frame with a "Premature end of JPEG file"
    on stderr, and the estimator would then call it a frame without markers."""
    pos, n, size = 2, len(data), None
    while True:
        if pos + 2 > n:
            return f"truncated JPEG (no end-of-image marker FFD9: the file ends after {n} bytes)"
        if data[pos] != 0xFF:
            return f"corrupt JPEG (no marker at byte {pos})"
        kind = data[pos + 1]
        if kind == 0xFF:  # fill bytes before a marker
            pos += 1
            continue
        if kind == 0xD9:
            return "" if size is not None else "corrupt JPEG (no frame header)"
        if kind == 0x01 or 0xD0 <= kind <= 0xD7:  # markers without a length
            pos += 2
            continue
        if pos + 4 > n:
            return f"truncated JPEG (no end-of-image marker FFD9: the file ends after {n} bytes)"
        length = (data[pos + 2] << 8) | data[pos + 3]
        if 0xC0 <= kind <= 0xCF and kind not in (0xC4, 0xC8, 0xCC) and pos + 9 <= n:
            h, w = struct.unpack(">HH", data[pos + 5:pos + 9])
            problem = _size_problem(w, h)
            if problem:
                return problem
            size = (w, h)
        pos += 2 + length
        if kind == 0xDA:  # entropy-coded data up to the next marker that is not a stuffed FF or a restart
            while True:
                pos = data.find(b"\xff", pos)
                if pos < 0 or pos + 1 >= n:
                    return f"truncated JPEG (no end-of-image marker FFD9: the file ends after {n} bytes)"
                nxt = data[pos + 1]
                if nxt == 0 or 0xD0 <= nxt <= 0xD7 or nxt == 0xFF:
                    pos += 1 if nxt == 0xFF else 2
                    continue
                break


def _size_problem(w: int, h: int) -> str:
    if w == 0 or h == 0:
        return f"its header claims {w}x{h} px: no pixels"
    if w * h > max_image_pixels():
        return (f"its header claims {w}x{h} px ({w * h / 1e6:,.0f} Mpx), too large: OpenCV decodes at most "
                f"{max_image_pixels() / 1e6:,.0f} Mpx")
    return ""


def image_problem(data: bytes) -> str:
    """What is wrong with an image file's bytes ("" where nothing is seen), checked from its
    structure before any decoder runs: the size its header claims, and truncation (a JPEG without
    its end-of-image marker FFD9, a PNG without its IEND chunk). Formats other than PNG and JPEG
    are left to the decoder."""
    if not data:
        return "the file is empty"
    if data.startswith(PNG_SIGNATURE):
        return _png_problem(data)
    if data.startswith(b"\xff\xd8"):
        return _jpeg_problem(data)
    return ""


# What libjpeg prints (on fd 2, past Python) when the data runs short or is damaged; it then hands
# OpenCV a frame padded with grey, which the estimator would read as a frame without markers.
# ("Corrupt JPEG data: N extraneous bytes before marker" is not among them: many UVC cameras' frames
# carry it and decode whole. libjpeg prints only an image's first warning, so damage after such a
# warning in a file with restart markers goes unheard.)
LIBJPEG_DAMAGE = ("premature end of data segment", "premature end of jpeg file", "bad huffman code")
def _libjpeg_damage(line: str) -> str:
    low = line.strip().lower()
    return next((d for d in LIBJPEG_DAMAGE if d in low), "")


def _decode_hearing_libjpeg(buf: np.ndarray, flags: int):
    """cv2.imdecode with what the decoder prints on fd 2 caught rather than left on the user's
    terminal: (image, its damage report or ""), or None where fd 2 cannot be borrowed (off the main
    thread: fd 2 is the whole process's, and a capture or node thread's output must not be held
    back; no fd 2; no temporary file). Whatever else reached fd 2 meanwhile (libpng's warnings, a
    log line) is passed on after the decode."""
    import cv2

    if threading.current_thread() is not threading.main_thread():
        return None
    try:
        heard = tempfile.TemporaryFile()
    except OSError:
        return None
    with heard:
        try:
            if sys.stderr is not None:
                sys.stderr.flush()
            saved = os.dup(2)
        except (OSError, ValueError):
            return None
        try:
            os.dup2(heard.fileno(), 2)
            img = cv2.imdecode(buf, flags)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            heard.seek(0)
            said = heard.read().decode("utf-8", "replace").splitlines()
            others = [line for line in said if not _libjpeg_damage(line)]
            if others:
                os.write(2, ("\n".join(others) + "\n").encode())
    damage = [d for d in map(_libjpeg_damage, said) if d]
    return img, damage[0] if damage else ""


def read_image(path, flags: int | None = None, who: str = "", fix: str = "", hear_decoder: bool = True) -> np.ndarray:
    """An image file decoded by OpenCV (grey unless `flags` say otherwise), or a one-line UserError
    "<who><path>: <what is wrong>[; <fix>]". The one reader of `vision --once`, `calibrate` and
    `--camera FOLDER`: OpenCV raises (a header claiming more pixels than it decodes) or returns a
    padded frame (a cut JPEG) where the user needs to hear which file is bad and why. With
    hear_decoder, a JPEG whose data libjpeg finds short or damaged is refused with its words (fd 2
    is borrowed for the decode: a reader in a flight's loop, whose files were heard at opening,
    passes False)."""
    import cv2

    p = Path(path)

    def refuse(problem):
        return UserError(f"{who}{path}: {problem}" + (f"; {fix}" if fix else ""))

    if p.is_dir():
        raise refuse("is a directory, not an image")
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise refuse("no such file")
    except OSError as exc:
        raise refuse(f"cannot be read ({exc.strerror or exc})")
    problem = image_problem(data)
    if problem:
        raise refuse(problem)
    mode = cv2.IMREAD_GRAYSCALE if flags is None else flags
    damage = ""
    try:
        buf = np.frombuffer(data, np.uint8)
        heard = _decode_hearing_libjpeg(buf, mode) if hear_decoder and data.startswith(b"\xff\xd8") else None
        img, damage = heard if heard is not None else (cv2.imdecode(buf, mode), "")
    except cv2.error as exc:  # what the checks above do not catch (other formats): OpenCV's reason, one line
        why = "too large for OpenCV" if "CV_IO_MAX_IMAGE_PIXELS" in str(exc) else (exc.err or "").strip()
        raise refuse(f"cannot be decoded ({why or 'OpenCV refused it'})")
    if damage:
        raise refuse(f"corrupt JPEG (libjpeg: {damage}: its data is cut or damaged)")
    if img is None or img.size == 0:
        raise refuse("cannot be read as an image (not a png, jpg, bmp, pgm or tiff OpenCV decodes)")
    return img


@dataclass(frozen=True)
class Frame:
    image: np.ndarray  # 8-bit grey (H, W)
    t_s: float  # capture time, node clock
    seq: int = 0


class SitlCamera:
    """Frames from sitl's CameraServer; capture time = arrival - the age the sender stamped.

    Each frame's pixels are received straight into the array handed on (recv_into: one copy,
    kernel to frame; no 1 MB receive buffer allocated per read, no growing and trimming of a byte
    buffer), and wait() wakes only once the rest of the frame is in (SO_RCVLOWAT), not at every
    TCP segment of it: 0.2 ms a frame less at 320x240 (docs/notes/cpu-budget.md, "CPU budget")."""

    name = "sitl"
    HEADER_SIZE = struct.calcsize(FRAME_HEADER)

    def __init__(self, host: str, port: int, connect_timeout_s: float = 5.0):
        self.addr = (host, port)
        self.sock = None
        self.received = 0
        self.lost = 0
        self._last_seq = 0
        self._frame_px = 0  # the last frame's pixel count: what wait() expects after a header
        self._connect_deadline = time.monotonic() + connect_timeout_s
        self._reset()

    def _reset(self):
        """At a frame boundary: a new connection's stream starts with a header."""
        self._header = bytearray(self.HEADER_SIZE)
        self._header_got = 0
        self._pending = None  # (seq, age_s, image, flat uint8 view) of the frame being received
        self._pixels_got = 0
        self._lowat = 0

    def _connect(self):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        try:
            s.connect(self.addr)
        except OSError:
            s.close()
            return
        s.setblocking(False)
        self.sock = s
        self._reset()

    def _drop_connection(self):
        self.sock.close()
        self.sock = None
        self._reset()

    def poll(self, now: float) -> list[Frame]:
        if self.sock is None:
            self._connect()
            if self.sock is None:
                return []
        out = []
        while self.sock is not None:
            try:
                if self._pending is None:
                    n = self.sock.recv_into(memoryview(self._header)[self._header_got:])
                else:
                    n = self.sock.recv_into(self._pending[3][self._pixels_got:])
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                n = 0
            if not n:
                self._drop_connection()
                break
            if self._pending is None:
                self._header_got += n
                if self._header_got < self.HEADER_SIZE:
                    continue
                magic, seq, w, h, _t_cap, age = struct.unpack(FRAME_HEADER, self._header)
                self._header_got = 0
                if magic != FRAME_MAGIC:  # lost sync: start again on a fresh stream
                    self._drop_connection()
                    break
                image = np.empty((h, w), dtype=np.uint8)
                self._pending = (seq, age, image, memoryview(image.reshape(-1)))
                self._pixels_got = 0
                self._frame_px = w * h
                if w * h:
                    continue
            else:
                self._pixels_got += n
            seq, age, image, flat = self._pending
            if self._pixels_got < len(flat):
                continue
            self._pending = None
            if self._last_seq and seq > self._last_seq + 1:
                self.lost += seq - self._last_seq - 1
            self._last_seq = seq
            self.received += 1
            out.append(Frame(image, now - age, seq))
        return out

    def _wake_at(self) -> int:
        """Bytes still missing of the frame under way (a whole frame of the last size if none is)."""
        if self._pending is not None:
            return len(self._pending[3]) - self._pixels_got
        missing = self.HEADER_SIZE - self._header_got
        if self._header_got == 0:
            missing += self._frame_px
        return missing

    def wait(self, timeout_s: float):
        """Until the frame under way is in (or the connection ended), at most timeout_s: the pose
        worker sleeps here instead of polling every few ms."""
        if self.sock is None:
            time.sleep(min(timeout_s, 0.01))  # not connected: poll() retries the connection
            return
        try:
            lowat = self._wake_at()
            if lowat != self._lowat:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVLOWAT, max(1, lowat))
                self._lowat = lowat
            select.select([self.sock], [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(min(timeout_s, 0.01))  # closed meanwhile: poll() says so

    def close(self):
        if self.sock is not None:
            self.sock.close()


class FolderCapture:
    """A folder of images, one every 1/fps seconds of the node's clock, in name order.

    Every image is read once when the folder is opened, so an unreadable file or one of another
    size is refused before the flight, in one line, instead of in the control loop. A file that
    becomes unreadable afterwards is a dropped frame, as a camera drops one."""

    name = "folder"

    def __init__(self, folder: Path, fps: float = 40.0, loop: bool = False):
        self.files = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_EXTS)
        if not self.files:
            raise UserError(f"camera {folder}: no images ({', '.join(IMAGE_EXTS)}) in this folder")
        self.frame_size = None  # (width, height), the same for every image
        for path in self.files:
            img = read_image(path, who="camera ", fix="remove it from the folder or replace it")
            size = (img.shape[1], img.shape[0])
            if self.frame_size is None:
                self.frame_size, first = size, path
            elif size != self.frame_size:
                raise UserError(f"camera {path}: {size[0]}x{size[1]} but {first.name} is "
                                f"{self.frame_size[0]}x{self.frame_size[1]}; a camera folder holds frames of one size")
        self.period_s, self.loop = 1.0 / fps, loop
        self.k = 0
        self.next_t = None
        self.dropped = 0

    def poll(self, now: float) -> list[Frame]:
        if self.next_t is None:
            self.next_t = now
        out = []
        while now >= self.next_t and (self.k < len(self.files) or self.loop):
            path = self.files[self.k % len(self.files)]
            try:
                img = read_image(path, hear_decoder=False)
            except UserError:
                img = None
            if img is not None and (img.shape[1], img.shape[0]) == self.frame_size:
                out.append(Frame(img, self.next_t, self.k))
            else:
                self.dropped += 1
            self.k += 1
            self.next_t += self.period_s
        return out[-1:] if out else out

    def close(self):
        pass


class OpenCVCapture:
    """cv2.VideoCapture in a thread: V4L2 device, GStreamer pipeline or video file."""

    def __init__(self, source, api: int, clock, capture_delay_s: float = 0.02, name: str = "v4l2",
                 width: int | None = None, height: int | None = None, realtime_file: bool = False):
        import cv2

        self.name, self.clock, self.delay_s = name, clock, capture_delay_s
        self.cap = cv2.VideoCapture(source, api)
        if not self.cap.isOpened():
            raise UserError(f"camera {source!r}: cannot be opened ({name}); check the device, "
                            f"`v4l2-ctl --list-devices`, and that nothing else holds it")
        if width and height:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        fps = self.cap.get(cv2.CAP_PROP_FPS)
        self.file_period_s = 1.0 / fps if realtime_file and fps and fps > 0 else 0.0
        self._lock = threading.Lock()
        self._fresh = threading.Condition(self._lock)  # a frame is in, or the stream ended
        self._latest: Frame | None = None
        self.dropped = 0
        self.ended = False
        self._stop = False
        self._cv2 = cv2
        self.thread = threading.Thread(target=self._run, name=f"capture-{name}", daemon=True)
        self.thread.start()

    def _run(self):
        seq = 0
        while not self._stop:
            ok, img = self.cap.read()
            t = self.clock.now() - self.delay_s
            if not ok:
                with self._lock:
                    self.ended = True
                    self._fresh.notify_all()
                return
            if img.ndim == 3:
                img = self._cv2.cvtColor(img, self._cv2.COLOR_BGR2GRAY)
            seq += 1
            with self._lock:
                if self._latest is not None:
                    self.dropped += 1
                self._latest = Frame(img, t, seq)
                self._fresh.notify_all()
            if self.file_period_s:
                self.clock.sleep_until(self.clock.now() + self.file_period_s)

    def poll(self, now: float) -> list[Frame]:
        with self._lock:
            f, self._latest = self._latest, None
        return [f] if f is not None else []

    def wait(self, timeout_s: float):
        """Until a frame is in (or the stream ended), at most timeout_s."""
        with self._lock:
            self._fresh.wait_for(lambda: self._latest is not None or self.ended, timeout_s)

    def close(self):
        self._stop = True
        self.thread.join(timeout=1.0)
        self.cap.release()


def open_capture(spec: str, clock, fps: float = 40.0, width: int | None = None, height: int | None = None):
    import cv2

    if spec.startswith("sitl:"):
        host, _, port = spec[5:].rpartition(":")
        try:
            return SitlCamera(host or "127.0.0.1", int(port))
        except ValueError:
            raise UserError(f"camera {spec!r}: use sitl:HOST:PORT")
    if spec.startswith("gst:"):
        return OpenCVCapture(spec[4:], cv2.CAP_GSTREAMER, clock, name="gstreamer")
    if spec.isdigit():
        return OpenCVCapture(int(spec), cv2.CAP_V4L2, clock, width=width, height=height)
    p = Path(spec)
    if spec.startswith("/dev/video"):
        if not p.exists():
            raise UserError(f"camera {spec}: no such device; list them with `v4l2-ctl --list-devices`")
        return OpenCVCapture(spec, cv2.CAP_V4L2, clock, width=width, height=height)
    if p.is_dir():
        return FolderCapture(p, fps)
    if p.is_file():
        return OpenCVCapture(spec, cv2.CAP_ANY, clock, capture_delay_s=0.0, name="file", realtime_file=True)
    raise UserError(f"camera {spec!r}: not a device, folder, video file, gst: pipeline or sitl:HOST:PORT")
