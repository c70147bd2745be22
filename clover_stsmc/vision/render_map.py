"""Printable images of a marker map: true scale for printing, and a labelled top view for checking."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import UserError
from .maps import MarkerMap, get_dictionary

MAX_PIXELS = 400_000_000


def render_printable(m: MarkerMap, path: str | Path, dpi: float = 150.0, margin_m: float = 0.1) -> tuple:
    """The floor markers at true scale (PNG with its DPI, or PDF at the same scale). Returns the size in px."""
    import cv2
    from PIL import Image

    flat = [mk for mk in m.markers if abs(mk.rotation()[2, 2] - 1) < 1e-9]
    if not flat:
        raise UserError(f"{m.source}: no marker lies flat on the floor; nothing to print")
    px_per_m = dpi / 0.0254
    c = np.array([mk.corners_map_m() for mk in flat]).reshape(-1, 3)
    lo, hi = c[:, :2].min(axis=0) - margin_m, c[:, :2].max(axis=0) + margin_m
    W, H = int(math.ceil((hi[0] - lo[0]) * px_per_m)), int(math.ceil((hi[1] - lo[1]) * px_per_m))
    if W * H > MAX_PIXELS:
        raise UserError(f"the map at {dpi:g} dpi would be {W}x{H} px; lower --dpi")
    img = np.full((H, W), 255, dtype=np.uint8)
    d = get_dictionary(m.dictionary)
    for mk in flat:
        side = max(int(round(mk.length_m * px_per_m)), d.markerSize + 2)
        tile = cv2.aruco.generateImageMarker(d, mk.id, side, borderBits=1)
        corners_px = np.array([[(x - lo[0]) * px_per_m, (hi[1] - y) * px_per_m] for x, y, _ in mk.corners_map_m()],
                              dtype=np.float32)
        src = np.array([[0, 0], [side, 0], [side, side], [0, side]], dtype=np.float32)
        x0, y0 = np.floor(corners_px.min(axis=0)).astype(int)
        x1, y1 = np.ceil(corners_px.max(axis=0)).astype(int) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        A = cv2.getAffineTransform(src[:3], corners_px[:3] - np.float32([x0, y0]))
        size = (x1 - x0, y1 - y0)
        warped = cv2.warpAffine(tile, A, size, flags=cv2.INTER_NEAREST, borderValue=255)
        mask = cv2.warpAffine(np.full_like(tile, 255), A, size, flags=cv2.INTER_NEAREST, borderValue=0)
        roi = img[y0:y1, x0:x1]
        roi[mask > 0] = warped[mask > 0]
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    pil = Image.fromarray(img)
    if p.suffix.lower() == ".pdf":
        pil.convert("RGB").save(p, "PDF", resolution=dpi)
    else:
        pil.save(p, dpi=(dpi, dpi))
    return W, H


def render_top_view(m: MarkerMap, path: str | Path):
    """Markers as squares with their ids, axes in metres, for checking a map at a glance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo, hi = m.bounds_m()
    span = max(hi[0] - lo[0], hi[1] - lo[1], 1.0)
    fig, ax = plt.subplots(figsize=(7, 7 * (hi[1] - lo[1] + 0.5) / (hi[0] - lo[0] + 0.5)))
    for mk in m.markers:
        c = mk.corners_map_m()
        ax.fill(c[:, 0], c[:, 1], color="black" if abs(mk.rotation()[2, 2] - 1) < 1e-9 else "tab:orange", alpha=0.8)
        ax.plot(c[[0, 1], 0], c[[0, 1], 1], color="tab:red", lw=1.5)  # the marker's top edge
        ax.text(mk.xyz_m[0], mk.xyz_m[1], str(mk.id), color="white", ha="center", va="center",
                fontsize=max(5, min(11, 60 / math.sqrt(len(m.markers)))))
    ax.annotate("", xy=(lo[0] + 0.25 * span, lo[1] - 0.3), xytext=(lo[0], lo[1] - 0.3),
                arrowprops=dict(arrowstyle="->"))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, map right = east)")
    ax.set_ylabel("y (m, map top = north)")
    ax.set_title(f"{Path(m.source).name}: {len(m.markers)} markers, {m.dictionary} (red: top edge)")
    ax.grid(alpha=0.3)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
