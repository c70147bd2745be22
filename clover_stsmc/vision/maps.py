"""ArUco marker maps: our YAML format and the Clover's text maps, strictly validated.

Map frame (the Clover's ``aruco_map``): x to the map's right, y to its top, z out of the
markers' plane (up out of a floor; down out of a ceiling, see map_frame_in_ned), metres. A marker's pose is (x, y, z, yaw, pitch, roll) with R = Rz(yaw) Ry(pitch) Rx(roll)
(extrinsic Z, Y, X, as ROS's setRPY); in its own frame (x right, y up, z out of the face) its
corners are (-h, +h), (+h, +h), (+h, -h), (-h, -h): top-left first, clockwise, which is the
order OpenCV's detector returns them in.

YAML::

    dictionary: DICT_4X4_250
    markers:
      - {id: 0, length_m: 0.33, xyz_m: [0, 9, 0], ypr_rad: [0, 0, 0]}   # ypr_rad optional
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..yamlio import Fields, MAX_FILE_BYTES, load_yaml

DEFAULT_DICTIONARY = "DICT_4X4_250"
BUILTIN_DIR = Path(__file__).resolve().parents[1] / "maps"


def dictionary_names() -> list[str]:
    import cv2

    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))


def dictionary_size(name: str) -> int:
    import cv2

    return int(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0])


def get_dictionary(name: str):
    import cv2

    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def rot_zyx(yaw: float, pitch: float, roll: float) -> np.ndarray:
    cy, sy, cp, sp, cr, sr = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


PLACEMENTS = ("floor", "ceiling")
# The map frame's axes in NED. On the floor the map's x is east and its y north (z up). On the
# ceiling the Clover snaps aruco_map to its map_flipped frame (clover.launch:
# `static_transform_publisher 0 0 0 3.1415926 3.1415926 0 map map_flipped`, yaw pi then pitch pi:
# a half turn about x), so x stays east, y points south and z down, out of the ceiling's markers
# towards the room.
_R_NED_MAP = {"floor": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
              "ceiling": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])}


def map_frame_in_ned(placement: str = "floor", ceiling_height_m: float = 0.0) -> tuple:
    """(R (3, 3), origin (3,)): NED = R @ p_map + origin. The NED origin is on the floor under the
    map's origin in both cases, so a ceiling map's origin lies ceiling_height_m above it and the
    node's heights stay heights above the floor, as over a floor map."""
    if placement not in _R_NED_MAP:
        raise ValueError(f"placement must be one of {', '.join(PLACEMENTS)}, got {placement!r}")
    origin = np.zeros(3) if placement == "floor" else np.array([0.0, 0.0, -float(ceiling_height_m)])
    return _R_NED_MAP[placement].copy(), origin


@dataclass(frozen=True)
class Marker:
    id: int
    length_m: float
    xyz_m: tuple  # centre in the map frame
    ypr_rad: tuple = (0.0, 0.0, 0.0)

    def rotation(self) -> np.ndarray:
        return rot_zyx(*self.ypr_rad)

    def corners_map_m(self) -> np.ndarray:
        """(4, 3): top-left, top-right, bottom-right, bottom-left, in the map frame."""
        h = self.length_m / 2
        local = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        return local @ self.rotation().T + np.asarray(self.xyz_m)


@dataclass(frozen=True)
class MarkerMap:
    markers: tuple
    dictionary: str = DEFAULT_DICTIONARY
    source: str = "<generated>"

    def __post_init__(self):
        object.__setattr__(self, "_by_id", {m.id: k for k, m in enumerate(self.markers)})
        object.__setattr__(self, "_corners", np.array([m.corners_map_m() for m in self.markers]).reshape(-1, 4, 3))

    @property
    def ids(self) -> np.ndarray:
        return np.array([m.id for m in self.markers], dtype=int)

    def index(self, marker_id: int) -> int | None:
        return self._by_id.get(int(marker_id))

    def indices(self, marker_ids: list) -> list:
        """Each id's index in the map, -1 where it is not in it; the ids as Python ints (a frame's
        ids.tolist()): one dict look-up each, a frame's few dozen without a call per id."""
        get = self._by_id.get
        return [get(i, -1) for i in marker_ids]

    def corners(self) -> np.ndarray:
        """(M, 4, 3) corners of every marker, in map order."""
        return self._corners

    def bounds_m(self) -> tuple:
        c = self._corners.reshape(-1, 3)
        return tuple(c.min(axis=0)), tuple(c.max(axis=0))


# ----------------------------------------------------------------------------- validation
def _overlap(a: Marker, b: Marker) -> bool:
    """Two markers overlap when they lie in one plane and their squares intersect (SAT)."""
    na, nb = a.rotation()[:, 2], b.rotation()[:, 2]
    if abs(float(na @ nb)) < 1 - 1e-6:
        return False
    if abs(float(na @ (np.asarray(b.xyz_m) - np.asarray(a.xyz_m)))) > 1e-4:
        return False
    if np.linalg.norm(np.subtract(a.xyz_m, b.xyz_m)) > (a.length_m + b.length_m) / math.sqrt(2):
        return False
    ra = a.rotation()
    pa = (a.corners_map_m() - np.asarray(a.xyz_m)) @ ra[:, :2]
    pb = (b.corners_map_m() - np.asarray(a.xyz_m)) @ ra[:, :2]
    for poly in (pa, pb):
        for k in range(4):
            edge = poly[(k + 1) % 4] - poly[k]
            axis = np.array([-edge[1], edge[0]])
            sa, sb = pa @ axis, pb @ axis
            if sa.max() <= sb.min() + 1e-9 or sb.max() <= sa.min() + 1e-9:
                return False
    return True


def validate(markers: list[Marker], lines: list, dictionary: str, source: str) -> MarkerMap:
    size = dictionary_size(dictionary)
    seen: dict = {}
    for m, line in zip(markers, lines):
        if not 0 <= m.id < size:
            raise ConfigError(source, f"marker {m.id}", f"id outside {dictionary} (ids 0..{size - 1})", line)
        if m.id in seen:
            raise ConfigError(source, f"marker {m.id}", f"duplicate id (first on line {seen[m.id]})", line)
        seen[m.id] = line
    # Sort by x then test only neighbours close in x: a 10x10 map is checked in milliseconds.
    order = sorted(range(len(markers)), key=lambda k: markers[k].xyz_m[0])
    for i, a_k in enumerate(order):
        a = markers[a_k]
        for b_k in order[i + 1:]:
            b = markers[b_k]
            if b.xyz_m[0] - a.xyz_m[0] > (a.length_m + b.length_m):
                break
            if _overlap(a, b):
                first, second = sorted((a_k, b_k))
                raise ConfigError(source, f"marker {markers[second].id}",
                                  f"overlaps marker {markers[first].id}; check its position and length", lines[second])
    if not markers:
        raise ConfigError(source, "markers", "the map has no markers")
    return MarkerMap(tuple(markers), dictionary, source)


def _dictionary(name, source: str, line=None) -> str:
    names = dictionary_names()
    if not isinstance(name, str) or name not in names:
        raise ConfigError(source, "dictionary", f"unknown dictionary {name!r}; use one of DICT_4X4_250, "
                          f"DICT_5X5_1000, DICT_APRILTAG_36h11, ... ({len(names)} known)", line)
    return name


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


# ----------------------------------------------------------------------------- YAML
def parse_yaml_map(data, source: str) -> MarkerMap:
    f = Fields(data, source, "")
    dictionary = _dictionary(f.raw("dictionary", DEFAULT_DICTIONARY), source, f.line_of("dictionary"))
    raw = f.raw("markers", None)
    f.done()
    if not isinstance(raw, list):
        raise ConfigError(source, "markers", "must be a list of {id, length_m, xyz_m, ypr_rad}", f.line_of("markers"))
    markers, lines = [], []
    for k, item in enumerate(raw):
        mf = Fields(item, source, f"markers[{k}]", f.line_of("markers"))
        line = min(mf.data.lines.values()) if getattr(mf.data, "lines", None) else mf.line
        mid = mf.number("id", -1, 0, 1e9, integer=True) if mf.has("id") else mf.fail("id", "missing")
        if not mf.has("length_m"):
            mf.fail("length_m", "missing (side of the black square, metres)")
        length = mf.raw("length_m")
        if not _finite(length) or length <= 0:
            mf.fail("length_m", f"must be a positive length in metres, got {length!r}")
        xyz = mf.raw("xyz_m", None)
        if not isinstance(xyz, list) or len(xyz) != 3 or not all(_finite(v) for v in xyz):
            mf.fail("xyz_m", f"must be [x, y, z] in metres, got {xyz!r}")
        ypr = mf.raw("ypr_rad", [0, 0, 0])
        if not isinstance(ypr, list) or len(ypr) != 3 or not all(_finite(v) for v in ypr):
            mf.fail("ypr_rad", f"must be [yaw, pitch, roll] in radians, got {ypr!r}")
        mf.done()
        markers.append(Marker(int(mid), float(length), tuple(map(float, xyz)), tuple(map(float, ypr))))
        lines.append(line)
    return validate(markers, lines, dictionary, source)


# ----------------------------------------------------------------------------- Clover text maps
def parse_text_map(text: str, source: str, dictionary: str = DEFAULT_DICTIONARY) -> MarkerMap:
    """``id length x y [z [yaw [pitch [roll]]]]`` per line; blank and ``#`` lines skipped."""
    markers, lines = [], []
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        parts = s.split()
        if len(parts) < 4 or len(parts) > 8:
            raise ConfigError(source, "line", f"expected 'id length x y [z yaw pitch roll]', got {len(parts)} fields", n)
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise ConfigError(source, "line", f"not a number in {s!r}", n)
        if not all(math.isfinite(v) for v in vals):
            raise ConfigError(source, "line", f"values must be finite, got {s!r}", n)
        if not vals[0].is_integer() or vals[0] < 0:
            raise ConfigError(source, "id", f"must be a whole number >= 0, got {parts[0]!r}", n)
        if vals[1] <= 0:
            raise ConfigError(source, f"marker {int(vals[0])}", f"length must be positive, got {parts[1]}", n)
        vals += [0.0] * (8 - len(vals))
        markers.append(Marker(int(vals[0]), vals[1], (vals[2], vals[3], vals[4]), (vals[5], vals[6], vals[7])))
        lines.append(n)
    return validate(markers, lines, dictionary, source)


def resolve_map_path(path: str | Path) -> Path:
    """A path, or the name of a shipped map (``map``, ``cmit``)."""
    p = Path(path)
    if not p.exists() and p.parent == Path(".") and not p.suffix:
        for ext in (".yaml", ".txt"):
            if (BUILTIN_DIR / (p.name + ext)).exists():
                return BUILTIN_DIR / (p.name + ext)
    return p


def load_map(path: str | Path, dictionary: str | None = None) -> MarkerMap:
    p = resolve_map_path(path)
    src = str(path)
    if p.suffix.lower() in (".yaml", ".yml"):
        m = parse_yaml_map(load_yaml(p, "map"), src)
        if dictionary is not None and dictionary != m.dictionary:
            raise ConfigError(src, "dictionary", f"the map says {m.dictionary} but {dictionary} was asked for")
        return m
    if not p.exists():
        raise ConfigError(src, "map", "no such file; give a .yaml or Clover .txt map, or a shipped one: map, cmit")
    if p.stat().st_size > MAX_FILE_BYTES:
        raise ConfigError(src, "map", "larger than 8 MiB; is this a map?")
    try:
        text = p.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError):
        raise ConfigError(src, "map", "cannot be read as UTF-8 text")
    return parse_text_map(text, src, _dictionary(dictionary or DEFAULT_DICTIONARY, src))


def _num(v: float) -> str:
    return f"{v:.12g}" if v != 0 else "0"


def to_yaml_text(m: MarkerMap) -> str:
    out = ["# ArUco map for clover-stsmc: map frame x right, y top, z up; metres, radians",
           f"dictionary: {m.dictionary}", "markers:"]
    for mk in m.markers:
        s = f"  - {{id: {mk.id}, length_m: {_num(mk.length_m)}, xyz_m: [{', '.join(_num(v) for v in mk.xyz_m)}]"
        if any(mk.ypr_rad):
            s += f", ypr_rad: [{', '.join(_num(v) for v in mk.ypr_rad)}]"
        out.append(s + "}")
    return "\n".join(out) + "\n"


def to_text(m: MarkerMap) -> str:
    out = ["# id length x y z rot_z rot_y rot_x"]
    for mk in m.markers:
        out.append(" ".join([str(mk.id), _num(mk.length_m), *map(_num, mk.xyz_m), *map(_num, mk.ypr_rad)]))
    return "\n".join(out) + "\n"


def save_map(m: MarkerMap, path: str | Path):
    p = Path(path)
    text = to_yaml_text(m) if p.suffix.lower() in (".yaml", ".yml") else to_text(m)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)


def generate_grid(rows: int, cols: int, length_m: float, spacing_x_m: float, spacing_y_m: float | None = None,
                  first_id: int = 0, origin_m=(0.0, 0.0), first: str = "top-left",
                  dictionary: str = DEFAULT_DICTIONARY) -> MarkerMap:
    """Like the Clover's genmap: ids along each row left to right, the first at the top-left
    (highest y) by default or at the bottom-left; (x0, y0) is the bottom-left marker's centre."""
    sy = spacing_x_m if spacing_y_m is None else spacing_y_m
    markers, lines = [], []
    for r in range(rows):
        for c in range(cols):
            row_y = (rows - 1 - r) if first == "top-left" else r
            markers.append(Marker(first_id + r * cols + c, float(length_m),
                                  (origin_m[0] + c * spacing_x_m, origin_m[1] + row_y * sy, 0.0)))
            lines.append(None)
    return validate(markers, lines, dictionary, "<generated>")
