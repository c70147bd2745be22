"""A flight log's oscillation metrics, from clover_stsmc/oscillation.py's functions (the
same oscillation.summary the node's closing summary, the campaign and the fault matrix report):
what tests/test_limit_cycle.py states its property with. Only the log reading lives here."""

from __future__ import annotations

import numpy as np

from clover_stsmc.node.log import fly_columns, read_log
from clover_stsmc.oscillation import line_ratio, summary, tilt_rad


def flight_metrics(log_path, skip_s: float = 3.0) -> dict:
    """The FLY rows of a node's log after skip_s of climb-in: tilt-setpoint median and p95 (deg), the
    horizontal u's std (m/s^2) and total variation (x plus y, m/s^2 per s), and its strongest
    0.5-3 Hz line against the band's median level (oscillation.horizontal_peak: peak_hz, peak_ratio)
    and against its own neighbourhood (oscillation.line_ratio: line_hz, line_ratio)."""
    c = fly_columns(read_log(log_path), ("roll_sp_rad", "pitch_sp_rad", "u_x_mps2", "u_y_mps2"), skip_s)
    t = c["t_s"]
    dt = float(np.median(np.diff(t)))
    roll, pitch = c["roll_sp_rad"], c["pitch_sp_rad"]
    u = np.stack([c["u_x_mps2"], c["u_y_mps2"]])
    m = {k: float(v) for k, v in summary(roll, pitch, u, dt).items()}
    m.update(tilt_sp_median_deg=float(np.degrees(np.median(tilt_rad(roll, pitch)))),
             u_xy_std_mps2=float(np.sqrt(np.sum(np.var(u, axis=1)))), duration_s=float(t[-1] - t[0]))
    m["line_hz"], m["line_ratio"] = line_ratio(u, dt)
    return m
