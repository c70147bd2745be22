"""The flight log: CSV, one row per loop tick, flushed at least every second and at every transition;
the flight's summary as JSON beside it at the end."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import math
from pathlib import Path

import numpy as np

from ..errors import UserError

AXES = ("x", "y", "z")
COLUMNS = (
    ["t_s", "state", "mode", "armed"]
    + [f"ref_{a}_m" for a in AXES] + [f"ref_v{a}_mps" for a in AXES]
    + [f"meas_{a}_m" for a in AXES] + ["pose_age_s"]
    + [f"est_{a}_m" for a in AXES] + [f"est_v{a}_mps" for a in AXES] + [f"dist_{a}_mps2" for a in AXES]
    + [f"s_{a}" for a in AXES] + [f"u_cmd_{a}_mps2" for a in AXES] + [f"u_{a}_mps2" for a in AXES]
    + ["roll_sp_rad", "pitch_sp_rad", "yaw_sp_rad", "roll_rad", "pitch_rad", "attitude_age_s", "thrust_sp", "hover_thrust", "streaming", "loop_dt_s", "overrun",
       "resyncs", "osc_rms_rad", "osc_level", "event"]
)


class FlightLog:
    """Rows are kept as given and formatted when they are flushed, a second's worth at a time: the
    disk holds the same rows at the same moments, and the formatting (58 columns) runs as one warm
    loop instead of once per tick on a core whose caches the idle 10 ms between ticks emptied
    (docs/notes/cpu-budget.md, "The cold tick": 55 -> 18 us a tick)."""

    FLUSH_S = 1.0

    def __init__(self, path: Path):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.f = open(self.path, "w", newline="", encoding="utf-8")
        except OSError as exc:
            raise UserError(f"cannot write the flight log {self.path} ({exc.strerror}); set node.log_dir")
        self.w = csv.writer(self.f)
        self.w.writerow(COLUMNS)
        self.f.flush()
        self._last_flush = -math.inf
        self.rows = 0
        self._pending: list[dict] = []

    def write(self, row: dict, now: float, force_flush: bool = False):
        self._pending.append(row.copy())  # the caller may go on changing its dict
        self.rows += 1
        if force_flush or now - self._last_flush >= self.FLUSH_S:
            self.flush(now)

    def flush(self, now: float | None = None):
        if self._pending:
            rows, self._pending = self._pending, []
            self.w.writerows([[_fmt(r.get(c, "")) for c in COLUMNS] for r in rows])
        self.f.flush()
        if now is not None:
            self._last_flush = now

    def write_summary(self, result) -> Path | None:
        return write_summary(self.path, result)

    def close(self):
        if not self.f.closed:
            self.flush()
            self.f.close()


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, bool):
        return int(v)
    return v


def read_log(path: str | Path) -> dict:
    """Columns as lists; a row cut mid-line (a killed process) or a malformed one is skipped."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise UserError(f"{path}: cannot read the flight log ({exc.strerror})")
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise UserError(f"{path}: the flight log is empty")
    if "t_s" not in header:
        raise UserError(f"{path}: not a clover-stsmc flight log (no t_s column)")
    cols = {h: [] for h in header}
    for row in reader:
        if len(row) != len(header):
            continue
        try:
            float(row[header.index("t_s")])
        except ValueError:
            continue
        for h, v in zip(header, row):
            cols[h].append(v)
    return cols


def summary_path(log_path: str | Path) -> Path:
    """flight-DATE.csv -> flight-DATE.summary.json"""
    return Path(log_path).with_suffix(".summary.json")


def write_summary(log_path: str | Path, result) -> Path | None:
    """The flight's result (node/flight.py's FlightResult) as JSON beside its log: what the closing
    summary says, for scripts. One that cannot be written is said, not raised: the flight is over."""
    d = dataclasses.asdict(result)
    d["transitions"] = [{"t_s": t, "from": a, "to": b, "reason": r} for t, a, b, r in result.transitions]
    d.pop("server", None)
    path = summary_path(log_path)
    try:
        path.write_text(json.dumps(d, indent=2, default=float) + "\n", encoding="utf-8")
    except OSError as exc:
        logging.getLogger(__name__).warning("cannot write the flight summary %s (%s)", path, exc.strerror)
        return None
    return path


def fly_columns(cols: dict, names, skip_s: float = 3.0) -> dict:
    """The FLY rows of read_log's columns after skip_s of climb-in, as float arrays by name
    (t_s always among them): what the oscillation figures of a finished flight are taken over."""
    fly = [k for k, s in enumerate(cols["state"]) if s == "FLY"]
    if not fly:
        return {name: np.empty(0) for name in ("t_s", *names)}
    t0 = float(cols["t_s"][fly[0]])
    idx = [k for k in fly if float(cols["t_s"][k]) >= t0 + skip_s]
    return {name: np.array([float(cols[name][k]) for k in idx]) for name in ("t_s", *names)}

