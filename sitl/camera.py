"""The synthetic downward camera: what the Clover's camera would see over the marker map (or, with
``placement: ceiling``, the upward camera under a ceiling map).

Each frame is rendered from the vehicle's true pose. The camera's distortion model is inverted
once, at start: every sub-pixel (3x3 per pixel) gets its ideal ray. The floor's markers are drawn
once into a texture (with coarser, area-averaged levels for views from higher up), and a frame is
one homography of those rays onto it, sampled by cv2.remap, then area-averaged to pixels, so
edges are anti-aliased as a real sensor integrates them: true to scale, true to the lens. Markers
off the floor (walls, raised) are ray-cast into the same sub-pixels. Then blur, exposure and noise.
Frames are queued with the capture time and delivered after the configured latency; the
estimator only ever sees pixels and timestamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from clover_stsmc._jit import njit
from clover_stsmc.vision.camera import CameraInfo, Extrinsics, default_extrinsics
from clover_stsmc.vision.maps import MarkerMap, get_dictionary, map_frame_in_ned

ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLOOR_LEVEL = 150.0
SUPERSAMPLE = 3  # 2 lost markers at the image's rim and 1.5 mm of worst-case pose error (vision_accuracy)
RIM = 3  # texels of bare floor around every texture level
FLOOR_RES_M = 0.004  # floor texture: 4 mm texels, each the area mean of 1 mm samples


@dataclass(frozen=True)
class CameraConfig:
    rate_hz: float = 40.0  # the Clover 4.2's camera
    latency_s: float = 0.02  # capture to delivery
    latency_jitter_s: float = 0.0  # uniform extra delay, per frame
    blur_sigma_px: float = 0.0
    noise_std: float = 0.0  # grey levels
    exposure: float = 1.0  # gain on the scene
    occluded_ids: tuple = ()
    ghost_ids: tuple = ()  # ids not in the map, printed beside real markers
    width: int = 320
    height: int = 240
    # The camera this far above where the vehicle's own would be: a vehicle standing on a take-off
    # pad over the map, so markers are in view before take-off. 0: a Clover on its legs, whose
    # camera a few cm above the floor sees no whole marker.
    raised_m: float = 0.0
    # Markers on the floor (the camera looks down) or on a ceiling this high above the floor (the
    # camera looks up; the map frame is the Clover's flipped one, vision.maps.map_frame_in_ned).
    placement: str = "floor"
    ceiling_m: float = 3.0


@njit
def _floor_maps(nx, ny, M, sign, tw, th, map_x, map_y):
    """Where each sub-pixel's ray meets the floor, in texel coordinates (M: ray -> homogeneous
    texel), for cv2.remap. Rays that miss the texture (beyond it, above the horizon, NaN) are
    pointed into its bare rim instead of outside it: the remap's border path is ten times slower
    per pixel. Branch-free, so it vectorizes."""
    H, W = nx.shape
    f = np.float32  # single precision: 1e-4 texel at 3,000 texels, and twice the lanes
    M = M * sign  # the same homography, with w > 0 for the rays that reach the floor
    m00, m01, m02, m10, m11, m12 = f(M[0, 0]), f(M[0, 1]), f(M[0, 2]), f(M[1, 0]), f(M[1, 1]), f(M[1, 2])
    m20, m21, m22 = f(M[2, 0]), f(M[2, 1]), f(M[2, 2])
    lo, u_hi, v_hi, zero = f(1.0), f(tw - 2.0), f(th - 2.0), f(0.0)
    for r in range(H):
        for c in range(W):
            x, y = nx[r, c], ny[r, c]
            hw = m20 * x + m21 * y + m22
            u = (m00 * x + m01 * y + m02) / hw
            v = (m10 * x + m11 * y + m12) / hw
            ok = (hw > zero) & (u > lo) & (u < u_hi) & (v > lo) & (v < v_hi)  # NaN fails
            map_x[r, c] = u if ok else lo
            map_y[r, c] = v if ok else lo


def marker_texture(dictionary, marker_id: int, cell_px: int = 8) -> np.ndarray:
    """The printed marker with one cell of white around it (the quiet zone detectors need)."""
    import cv2

    bits = dictionary.markerSize + 2
    img = cv2.aruco.generateImageMarker(dictionary, int(marker_id), bits * cell_px, borderBits=1)
    return np.pad(img, cell_px, constant_values=255).astype(np.float32)


class SyntheticCamera:
    def __init__(self, marker_map: MarkerMap, camera: CameraInfo, extrinsics: Extrinsics | None = None,
                 cfg: CameraConfig = CameraConfig(), seed: int = 0, supersample: int = SUPERSAMPLE):
        self.map, self.cam, self.cfg = marker_map, camera, cfg
        self.ext = extrinsics or default_extrinsics(cfg.placement)
        # The map frame in the simulator's NED, which is the node's when its vision.placement and
        # ceiling_height_m say the same. In the map frame a ceiling is the floor's geometry (markers
        # at z = 0 facing +z, the camera at z > 0 looking back at them), so only this changes.
        R, o = map_frame_in_ned(cfg.placement, cfg.ceiling_m)
        self._R_map_ned, self._o_ned = R.T.copy(), o
        self.rng = np.random.default_rng(seed)  # capture timing (jitter)
        self.noise_rng = np.random.default_rng([seed, 1])  # pixel noise, drawn by the render thread
        d = get_dictionary(marker_map.dictionary)
        self.cells = d.markerSize + 2
        self.tex = {m.id: marker_texture(d, m.id) for m in marker_map.markers}
        self._dict = d
        ss = self.ss = int(supersample)
        u = (np.arange(camera.width * ss) + 0.5) / ss - 0.5
        v = (np.arange(camera.height * ss) + 0.5) / ss - 0.5
        uu, vv = np.meshgrid(u, v)
        n = camera.undistort_to_normalized(np.stack([uu.ravel(), vv.ravel()], axis=1))
        self.rays = np.concatenate([n, np.ones((n.shape[0], 1))], axis=1).astype(np.float32).reshape(camera.height * ss,
                                                                                 camera.width * ss, 3)
        self.n_lo, self.n_hi = n.min(axis=0), n.max(axis=0)
        self.rays32 = self.rays.reshape(-1, 3).astype(np.float32)
        # The lens, once: each sub-pixel's undistorted ray (x/z, y/z); a frame maps them through
        # one homography onto the floor texture.
        self.nx = np.ascontiguousarray(self.rays[..., 0])
        self.ny = np.ascontiguousarray(self.rays[..., 1])
        self.map_x, self.map_y = np.empty_like(self.nx), np.empty_like(self.ny)
        # Sub-pixel spacing in normalized coordinates at the principal point (the level choice).
        self.dn_centre = 1.0 / (ss * math.sqrt(abs(camera.K[0, 0] * camera.K[1, 1])))
        self._floor = None  # (key, texture levels, z0, x_min, y_max, the markers off the floor)
        self.next_t = 0.0
        self.queue: list = []  # (deliver_t, capture_t, future image)
        self._worker = None  # the render thread, started by the first capture
        self.realtime = False  # True: never wait for a render (see step)
        self._last_frame = None
        self.dropped_busy = 0  # captures skipped in real time while the last frame was being drawn
        self.frames = 0

    def _ghosts(self, cfg: CameraConfig) -> list:
        # Ghosts: foreign ids (or map ids printed a second time) in the gaps of the map, one
        # beside every map marker, so whatever the camera sees includes some.
        out = []
        for k, m in enumerate(self.map.markers if cfg.ghost_ids else ()):
            gid = cfg.ghost_ids[k % len(cfg.ghost_ids)]
            out.append((gid, 0.6 * m.length_m, np.asarray(m.xyz_m) + np.array([0.5, 0.5, 0.0]), np.eye(3),
                        marker_texture(self._dict, gid)))
        return out

    # ------------------------------------------------------------------ geometry
    def camera_pose(self, pos_ned_m, R_ned_body):
        """Camera centre and rotation (optical -> map) from the vehicle's NED pose."""
        R_mb = self._R_map_ned @ np.asarray(R_ned_body)
        p_map = self._R_map_ned @ (np.asarray(pos_ned_m, dtype=float) - self._o_ned)
        return p_map + R_mb @ self.ext.t_body_m, R_mb @ self.ext.R_body_cam

    def _planes(self, cfg: CameraConfig):
        for m in self.map.markers:
            if m.id in cfg.occluded_ids:
                continue
            yield m.length_m, np.asarray(m.xyz_m), m.rotation(), self.tex[m.id]
        for gid, length, c, R, tex in self._ghosts(cfg):
            yield length, c, R, tex

    def _on_floor(self, R, centre, z0) -> bool:
        return abs(R[2, 2] - 1.0) < 1e-9 and abs(centre[2] - z0) < 1e-9

    def _floor_texture(self, cfg: CameraConfig):
        """The floor's markers (flat, at the map's most common height) drawn once into one
        texture, so a frame is one projective resampling of it instead of a loop over markers."""
        import cv2

        key = (tuple(cfg.occluded_ids), tuple(cfg.ghost_ids))
        if self._floor is not None and self._floor[0] == key:
            return self._floor
        zs = [round(m.xyz_m[2], 9) for m in self.map.markers if abs(m.rotation()[2, 2] - 1) < 1e-9]
        z0 = max(set(zs), key=zs.count) if zs else 0.0
        planes = list(self._planes(cfg))
        flat = [(L, c, R, t) for L, c, R, t in planes if self._on_floor(R, c, z0)]
        others = [(L, c, R, t) for L, c, R, t in planes if not self._on_floor(R, c, z0)]
        res = FLOOR_RES_M
        if flat:
            pts = np.array([c for _, c, _, _ in flat])
            span = max(L for L, _, _, _ in flat)
            lo, hi = pts[:, :2].min(axis=0) - span - 0.5, pts[:, :2].max(axis=0) + span + 0.5
        else:
            lo, hi = np.zeros(2), np.full(2, res)
        W, H = int(math.ceil((hi[0] - lo[0]) / res)), int(math.ceil((hi[1] - lo[1]) / res))
        tex = np.full((H, W), FLOOR_LEVEL, dtype=np.float32)  # float: no rounding in the sampler
        fine = 4  # each texel is the area mean of 4x4 samples: marker edges land between texels exactly
        for L, c, R, t in flat:
            half = L / 2 * (self.cells + 2) / self.cells
            reach = half * math.sqrt(2)
            c0, c1 = max(int((c[0] - reach - lo[0]) / res), 0), min(int(math.ceil((c[0] + reach - lo[0]) / res)), W)
            r0, r1 = max(int((hi[1] - c[1] - reach) / res), 0), min(int(math.ceil((hi[1] - c[1] + reach) / res)), H)
            if c0 >= c1 or r0 >= r1:
                continue
            fc = (np.arange((c1 - c0) * fine) + 0.5) / fine + c0
            fr = (np.arange((r1 - r0) * fine) + 0.5) / fine + r0
            cols, rows = np.meshgrid(fc, fr)
            X, Y = lo[0] + cols * res - c[0], hi[1] - rows * res - c[1]
            u, v = X * R[0, 0] + Y * R[1, 0], X * R[0, 1] + Y * R[1, 1]
            inside = ((np.abs(u) < half) & (np.abs(v) < half)).astype(np.float32)
            S = t.shape[0]
            tc = np.clip(((u + half) / (2 * half) * S).astype(int), 0, S - 1)
            tr = np.clip(((half - v) / (2 * half) * S).astype(int), 0, S - 1)
            val = t[tr, tc] * inside
            size = (c1 - c0, r1 - r0)
            cover = cv2.resize(inside, size, interpolation=cv2.INTER_AREA)
            paint = cv2.resize(val, size, interpolation=cv2.INTER_AREA)
            roi = tex[r0:r1, c0:c1]
            roi[:] = roi * (1.0 - cover) + paint
        # Level k has texels 2^k as wide, each the area mean of four of level k-1: a view from
        # higher up samples a level whose texels are no smaller than its sub-pixels (no aliasing).
        levels = [tex]
        while min(levels[-1].shape) >= 64:
            t = levels[-1]
            h2, w2 = t.shape[0] // 2, t.shape[1] // 2
            levels.append(cv2.resize(t[:2 * h2, :2 * w2], (w2, h2), interpolation=cv2.INTER_AREA))
        levels = [np.clip(np.rint(t), 0, 255).astype(np.uint8) for t in levels]  # 4x less to stream
        for t in levels:  # the rim the renderer points the rays that miss the floor's markers at
            t[:RIM], t[-RIM:], t[:, :RIM], t[:, -RIM:] = FLOOR_LEVEL, FLOOR_LEVEL, FLOOR_LEVEL, FLOOR_LEVEL
        self._floor = (key, levels, z0, float(lo[0]), float(hi[1]), others)
        return self._floor

    def render(self, pos_ned_m, R_ned_body, cfg: CameraConfig | None = None) -> np.ndarray:
        """The frame seen from this pose, with what cfg (default: the camera's own) says."""
        import cv2

        cfg = cfg or self.cfg

        C, R_mc = self.camera_pose(pos_ned_m, R_ned_body)
        R_cm = R_mc.T
        H, W = self.rays.shape[:2]
        ss = self.ss
        _, levels, z0, x_lo, y_hi, others = self._floor_texture(cfg)
        # Floor plane z = z0: (X w, Y w, w) = A r for each ray r in the optical frame.
        e = R_mc
        A = np.stack([C[0] * e[2] + (z0 - C[2]) * e[0], C[1] * e[2] + (z0 - C[2]) * e[1], e[2]])
        res = FLOOR_RES_M
        S = np.array([[1 / res, 0, -x_lo / res - 0.5], [0, -1 / res, y_hi / res - 0.5], [0, 0, 1]])
        M = S @ A
        # The level: texels about the size of a sub-pixel's footprint at the principal point
        # (floor, not round: a finer level is sharper, and the 3x3 sub-pixels still average it).
        w0 = M[2, 2]
        det = abs(np.linalg.det(M)) / abs(w0) ** 3 if w0 != 0 else np.inf  # |d(u, v)/d(x, y)| at r = e3
        footprint = math.sqrt(det) * self.dn_centre if np.isfinite(det) else 0.0
        k = int(min(max(math.floor(math.log2(footprint)) if footprint > 1 else 0, 0), len(levels) - 1))
        tex = levels[k]
        s_k = 0.5 ** k
        M = np.array([[s_k, 0, 0.5 * s_k - 0.5], [0, s_k, 0.5 * s_k - 0.5], [0, 0, 1]]) @ M
        # Rays that reach the floor point down towards it: w has the sign of (z0 - Cz).
        _floor_maps(self.nx, self.ny, M, 1.0 if z0 > C[2] else -1.0, float(tex.shape[1]), float(tex.shape[0]),
                    self.map_x, self.map_y)
        img = cv2.remap(tex, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=FLOOR_LEVEL).astype(np.float32)
        if others:
            with np.errstate(divide="ignore"):
                dz = self.rays32 @ e[2].astype(np.float32)
                depth = np.where(dz * (z0 - C[2]) > 0, (z0 - C[2]) / np.where(dz == 0, 1, dz), np.inf)
            depth = depth.reshape(H, W).astype(np.float32)
        for length, centre, R, tex in (others if others else ()):
            half = length / 2 * (self.cells + 2) / self.cells  # paper square: one white cell around
            local = np.array([[-half, half, 0], [half, half, 0], [half, -half, 0], [-half, -half, 0]])
            pc = (local @ R.T + centre - C) @ R_cm.T
            if np.any(pc[:, 2] <= 1e-3):
                continue
            n = pc[:, :2] / pc[:, 2:3]
            lo, hi = np.maximum(n.min(axis=0), self.n_lo), np.minimum(n.max(axis=0), self.n_hi)
            if np.any(lo >= hi):
                continue
            gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 5), np.linspace(lo[1], hi[1], 5))
            grid = np.stack([gx.ravel(), gy.ravel(), np.ones(25)], axis=1)
            px = self.cam.project(grid) * ss + (ss - 1) / 2
            c0, r0 = np.floor(px.min(axis=0)).astype(int) - 2 * ss
            c1, r1 = np.ceil(px.max(axis=0)).astype(int) + 2 * ss
            c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, W), min(r1, H)
            if c0 >= c1 or r0 >= r1:
                continue
            d_map = self.rays[r0:r1, c0:c1] @ R_mc.T  # ray directions in the map
            normal = R[:, 2]
            denom = d_map @ normal
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((centre - C) @ normal) / denom
            hit = C + t[..., None] * d_map - centre
            u = hit @ R[:, 0]
            v = hit @ R[:, 1]
            inside = (t > 0) & (np.abs(u) < half) & (np.abs(v) < half) & (t < depth[r0:r1, c0:c1])
            if not inside.any():
                continue
            S = tex.shape[0]
            col = np.clip(((u + half) / (2 * half) * S).astype(int), 0, S - 1)
            row = np.clip(((half - v) / (2 * half) * S).astype(int), 0, S - 1)
            patch = img[r0:r1, c0:c1]
            patch[inside] = tex[row[inside], col[inside]]
            depth[r0:r1, c0:c1][inside] = t[inside]
        out = cv2.resize(img, (self.cam.width, self.cam.height), interpolation=cv2.INTER_AREA)
        if cfg.exposure != 1.0:
            out = out * cfg.exposure
        if cfg.blur_sigma_px > 0:
            out = cv2.GaussianBlur(out, (0, 0), cfg.blur_sigma_px)
        if cfg.noise_std > 0:
            out = out + self.noise_rng.normal(0.0, cfg.noise_std, out.shape).astype(np.float32)
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)

    # ------------------------------------------------------------------ timing
    def step(self, t_s: float, pos_ned_m, R_ned_body) -> list:
        """Capture when a frame is due; return the frames whose latency has passed.

        A frame is rendered on a thread of its own while the physics steps on (OpenCV and the
        kernel let go of the GIL): the capture latency hides the render, and a simulator on a slow
        machine keeps its 250 Hz instead of stalling a render's length 40 times a second. One
        worker, in capture order, so frames (and their noise) are the same as rendered inline.

        In real time (``realtime``, set by the simulator's command) the loop never waits for a
        render: a frame goes out when its latency has passed and it is drawn, and a capture due
        while the last is still being drawn is dropped, as a camera driver with a full pipeline
        drops it. Lockstep (the default) waits, so a flight is the same on any machine."""
        if t_s >= self.next_t:
            self.next_t = max(self.next_t + 1.0 / self.cfg.rate_hz, t_s)
            if self.realtime and self._last_frame is not None and not self._last_frame.done():
                self.dropped_busy += 1
                return self._deliver(t_s)
            delay = self.cfg.latency_s + (self.rng.uniform(0, self.cfg.latency_jitter_s)
                                          if self.cfg.latency_jitter_s else 0.0)
            if self._worker is None:
                from concurrent.futures import ThreadPoolExecutor
                self._worker = ThreadPoolExecutor(1, thread_name_prefix="camera")
            pos = np.array(pos_ned_m, dtype=float)
            pos[2] -= self.cfg.raised_m
            frame = self._worker.submit(self.render, pos,
                                        np.array(R_ned_body, dtype=float), self.cfg)
            self._last_frame = frame
            self.queue.append((t_s + delay, t_s, frame))
            self.queue.sort(key=lambda q: q[0])
            self.frames += 1
        return self._deliver(t_s)

    def _deliver(self, t_s: float) -> list:
        out = []
        while self.queue and self.queue[0][0] <= t_s + 1e-9:
            if self.realtime and not self.queue[0][2].done():
                break  # late: it goes out when drawn, with its true age
            deliver_t, capture_t, frame = self.queue.pop(0)
            out.append((deliver_t, capture_t, frame.result()))  # lockstep: waits if the render outlasts the latency
        return out

    def close(self):
        if self._worker is not None:
            self._worker.shutdown(wait=True, cancel_futures=True)
            self._worker = None

    def set_config(self, cfg: CameraConfig):
        """Change what the camera does mid-flight (fault injection): rate, latency, blur, exposure,
        occlusion, ghosts."""
        self.cfg = cfg  # frames already captured keep the configuration they were captured with


FRAME_MAGIC = b"CLVF"
FRAME_HEADER = "!4sIHHdd"  # magic, sequence, width, height, capture time (sim s), age at send (s)


class CameraServer:
    """Serves the synthetic camera's frames over TCP on loopback, as a network camera would:
    each frame is a header (sequence, size, capture time, its age when sent) and 8-bit pixels.
    A client that cannot keep up loses frames, like a real camera's driver drops them."""

    def __init__(self, camera: SyntheticCamera, host: str = "127.0.0.1", port: int = 0):
        import socket

        self.camera = camera
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(4)
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.clients: list = []
        self.seq = 0
        self.sent = 0
        self.dropped = 0
        self.blackout = False  # fault injection: frames captured but never delivered

    def _accept(self):
        import socket

        while True:
            try:
                c, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            c.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 * 1024 * 1024)
            c.setblocking(False)
            self.clients.append([c, b""])

    def step(self, t_s: float, pos_ned_m, R_ned_body):
        import struct

        self._accept()
        if not self.clients:
            self.camera.next_t = t_s  # nobody watching: do not render
            self.camera.queue.clear()
            return
        for deliver_t, capture_t, img in self.camera.step(t_s, pos_ned_m, R_ned_body):
            self.seq += 1
            if self.blackout:
                continue
            h, w = img.shape
            data = struct.pack(FRAME_HEADER, FRAME_MAGIC, self.seq, w, h, capture_t, t_s - capture_t) + img.tobytes()
            for cl in self.clients:
                if cl[1]:  # still sending the last frame: this one is dropped for that client
                    self.dropped += 1
                    continue
                cl[1] = data
            self.sent += 1
        self._flush()

    def _flush(self):
        for cl in list(self.clients):
            if not cl[1]:
                continue
            try:
                n = cl[0].send(cl[1])
                cl[1] = cl[1][n:]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                cl[0].close()
                self.clients.remove(cl)

    def close(self):
        self.camera.close()
        for cl in self.clients:
            cl[0].close()
        self.sock.close()


def make_camera_server(map_path: str, camera_info: str | None, cfg: CameraConfig, port: int = 0,
                       seed: int = 0, dictionary: str | None = None) -> CameraServer:
    """The synthetic camera over map_path (its markers in `dictionary` for a Clover .txt map, which
    cannot name one: the node's vision.dictionary), served on port."""
    from clover_stsmc.vision.camera import clover_camera, load_camera_info
    from clover_stsmc.vision.maps import load_map

    cam = load_camera_info(camera_info) if camera_info else clover_camera(cfg.width, cfg.height)
    if (cam.width, cam.height) != (cfg.width, cfg.height):
        cam = cam.rescaled(cfg.width, cfg.height)
    camera = SyntheticCamera(load_map(map_path, dictionary), cam, cfg=cfg, seed=seed)
    lo, hi = camera.map.bounds_m()
    # The first frame compiles the renderer and draws the floor texture (seconds on a fresh
    # install): pay it before serving, not in flight.
    centre = np.linalg.inv(camera._R_map_ned) @ [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 1.5] + camera._o_ned
    camera.render(centre, np.eye(3))
    return CameraServer(camera, port=port)
