"""Rows of the fault matrix, recorded by the tests that check them, printed at the end of the run.

Each row also carries the oscillation figures of the flight that row judged (the node's closing
summary: tilt-setpoint p95, the control's total variation, u's strongest 0.5-3 Hz line): a flight
is registered with `flown` when it lands, and the next `record` takes it."""

import json
import math
import os

# Where the rows go when the suite runs on several workers (pytest-xdist): each worker appends its
# rows to this file, and the controller, which flew none, prints them (tests/conftest.py).
ROWS_FILE_ENV = "CLOVER_STSMC_FAULT_ROWS"
RESULTS: list = []
_LAST: dict = {}


def flown(oscillation: dict):
    """The figures of the flight just flown (FlightResult.oscillation); the row recorded next shows them."""
    _LAST.clear()
    _LAST.update(oscillation or {})


def _figures(o: dict) -> tuple:
    if "tilt_sp_p95_deg" not in o:
        return ("-", "-", "-")
    peak = f"{o['peak_ratio']:.0f}x @ {o['peak_hz']:.2f} Hz" if math.isfinite(o["peak_ratio"]) else "-"
    n = o.get("backoffs", 0)
    backs = f" ({n} back-off{'s' if n > 1 else ''})" if n else ""
    return (f"{o['tilt_sp_p95_deg']:.1f} deg", f"{o['u_tv_per_s']:.1f}", peak + backs)


def record(fault: str, expected: str, observed: str, ok: bool):
    row = (fault, expected, observed, "pass" if ok else "FAIL") + _figures(_LAST)
    RESULTS.append(row)
    path = os.environ.get(ROWS_FILE_ENV)
    if path:
        with open(path, "a") as f:  # one short line a write: appends from two workers do not interleave
            f.write(json.dumps(row) + "\n")
    _LAST.clear()
    return ok


def recorded() -> list:
    """Every row of this run: from the workers' file when there is one, else this process's."""
    path = os.environ.get(ROWS_FILE_ENV)
    if path and os.path.exists(path):
        with open(path) as f:
            return [tuple(json.loads(ln)) for ln in f if ln.strip()]
    return list(RESULTS)


HEAD = ("fault", "expected", "observed", "pass", "tilt-sp p95", "u TV/s", "u peak 0.5-3 Hz")


def table(results=None) -> str:
    rows = [HEAD] + sorted(RESULTS if results is None else results)
    w = [max(len(r[i]) for r in rows) for i in range(len(HEAD))]
    line = lambda r: "| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(r)) + " |"
    return "\n".join([line(rows[0]), "|" + "|".join("-" * (x + 2) for x in w) + "|"] + [line(r) for r in rows[1:]])
