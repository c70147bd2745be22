"""Running a campaign: tasks on a local process pool or on Ray, results appended as they come (an
interrupted campaign keeps what it finished and resumes), then a summary, figures and tuned gains."""

from __future__ import annotations

import csv
import math
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

import numpy as np

from ..config import ControlConfig
from ..errors import UserError
from .batch import fly
from .spec import PARAMS, Campaign, flight_set, trajectory_of

METRICS = ("rms_error_m", "rms_given_m", "max_error_m", "settling_time_s", "control_tv_per_s", "crashed",
           "tilt_sp_p95_deg", "peak_hz", "peak_ratio")
GAIN_COLS = ("c1", "k1", "k2", "L", "eps_m", "C", "lead_s", "beta")
COLUMNS = (["task", "flight", "controller", "gain_point"] + list(PARAMS) + ["disturbance_phase_rad", "wind_direction_rad"]
           + [f"gain_{k}" for k in GAIN_COLS] + list(METRICS))


def run_task(c: Campaign, task: tuple) -> list[list]:
    """One task's flights, all at once; pure given the campaign and the task (seeded by its id)."""
    from .. import _jit

    _jit.configure()  # a Ray worker is a fresh process: its own cache folder and LLVM options (once)
    tid, controller, gp, lo, hi = task
    params = c.draw()
    gains = c.gain_points()[gp] if controller == "stsmc" else {}
    fs = flight_set(params, lo, hi, gains, c.airframe)
    rates = params["loop_rate_hz"][lo:hi]
    m = {k: np.empty(hi - lo, dtype=bool if k == "crashed" else float) for k in METRICS}
    from sitl.vehicle import load_airframe

    af = load_airframe(c.airframe)
    for r in np.unique(rates):  # one batch per loop rate: the N flights of a batch share the clock
        idx = np.flatnonzero(rates == r)
        part = fly(controller, trajectory_of(c), c.duration_s, fs.take(idx), ControlConfig(rate_hz=float(r)),
                   seed=(c.seed * 100_003 + tid) * 1_009 + int(round(r)), airframe=af)
        for k in METRICS:
            m[k][idx] = part[k]
    rows = []
    for i in range(hi - lo):
        f = lo + i
        rows.append([tid, f, controller, gp] + [float(params[k][f]) for k in PARAMS]
                    + [float(params["disturbance_phase_rad"][f]), float(params["wind_direction_rad"][f])]
                    + [gains.get(k, "") for k in GAIN_COLS]
                    + [float(m[k][i]) if k != "crashed" else int(m[k][i]) for k in METRICS])
    return rows


def done_tasks(path: Path, c: Campaign | None = None) -> set:
    """Tasks whose every flight is in the file (a task cut by an interruption is not done)."""
    if not path.exists():
        return set()
    with path.open(newline="") as fh:
        r = csv.reader(fh)
        header = next(r, None)
        if header != COLUMNS:
            raise UserError(f"{path}: not this campaign's results (other columns); use another --out")
        count: dict = {}
        for row in r:
            if len(row) == len(COLUMNS):
                count[int(row[0])] = count.get(int(row[0]), 0) + 1
    if c is None:
        return set(count)
    size = {t[0]: t[4] - t[3] for t in c.tasks()}
    return {t for t, k in count.items() if size.get(t) == k}


def _repair(path: Path, keep: set):
    """Keep only whole rows of whole tasks, so appending after an interruption repeats nothing."""
    with path.open(newline="") as fh:
        lines = fh.read().splitlines(keepends=True)
    good = [lines[0]] + [ln for ln in lines[1:] if ln.endswith("\n") and len(next(csv.reader([ln]))) == len(COLUMNS)
                         and int(ln.split(",", 1)[0]) in keep]
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(good))
    tmp.replace(path)


def run_campaign(c: Campaign, out: Path, backend: str = "local", workers: int | None = None,
                 ray_address: str | None = None, progress=None) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "flights.csv"
    finished = done_tasks(path, c)
    if path.exists():
        _repair(path, finished)
    tasks = [t for t in c.tasks() if t[0] not in finished]
    new = not path.exists()
    with path.open("a", newline="") as fh:
        w = csv.writer(fh)
        if new:
            w.writerow(COLUMNS)
            fh.flush()

        def write(rows):
            w.writerows(rows)
            fh.flush()  # results as they come: an interrupted campaign keeps them
            if progress is not None:
                progress(len(rows))

        if not tasks:
            return path
        if backend == "ray":
            _run_ray(c, tasks, write, ray_address)
        elif (workers or os.cpu_count() or 1) == 1 or len(tasks) == 1:
            for t in tasks:
                write(run_task(c, t))
        else:
            with ProcessPoolExecutor(max_workers=workers or os.cpu_count()) as pool:
                pending = {pool.submit(run_task, c, t) for t in tasks}
                while pending:
                    finished_now, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished_now:
                        write(fut.result())
    return path


def _run_ray(c: Campaign, tasks: list, write, address: str | None):
    try:
        import ray
    except ImportError:
        raise UserError("--backend ray needs Ray: pip install 'clover-stsmc[ray]'")
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(run_task)
        ref_c = ray.put(c)
        pending = [remote.remote(ref_c, t) for t in tasks]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for r in ready:
                write(ray.get(r))
    finally:
        if started:
            ray.shutdown()


# ----------------------------------------------------------------------------- results
def read_results(path: Path) -> dict:
    with Path(path).open() as fh:
        r = csv.reader(fh)
        header = next(r)
        rows = [row for row in r if len(row) == len(header)]
    cols = {h: [row[i] for row in rows] for i, h in enumerate(header)}
    out = {}
    for h, v in cols.items():
        if h == "controller":
            out[h] = np.array(v)
        else:
            out[h] = np.array([float(x) if x != "" else np.nan for x in v])
    return out


def groups(res: dict) -> dict:
    """(controller, gain point) -> row mask."""
    keys = sorted(set(zip(res["controller"], res["gain_point"].astype(int))))
    return {k: (res["controller"] == k[0]) & (res["gain_point"] == k[1]) for k in keys}


def _median(x) -> float:
    """Median of the finite values (a crashed flight's oscillation figures are NaN); NaN if none,
    or if the results predate the column."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else math.nan


def summary(res: dict) -> list[dict]:
    """Per (controller, gain point): the tracking error's median, p95 and worst, the failure rate,
    and the oscillation figures' medians over the flights: total variation of u, tilt-setpoint p95
    (deg) and the strongest 0.5-3 Hz line of u (its frequency and ratio to the band's median level)."""
    out = []
    nan = np.full(len(res["controller"]), np.nan)
    for (ctrl, gp), m in groups(res).items():
        rms = res["rms_error_m"][m]
        ok = np.isfinite(rms)
        good = rms[ok]
        given = res["rms_given_m"][m][ok] if "rms_given_m" in res else good
        out.append({"controller": ctrl, "gain_point": gp, "flights": int(m.sum()),
                    "median_given_cm": float(np.median(given) * 100) if given.size else math.inf,
                    "p95_given_cm": float(np.percentile(given, 95) * 100) if given.size else math.inf,
                    "worst_given_cm": float(given.max() * 100) if given.size else math.inf,
                    "median_cm": float(np.median(good) * 100) if good.size else math.inf,
                    "p95_cm": float(np.percentile(good, 95) * 100) if good.size else math.inf,
                    "worst_cm": float(good.max() * 100) if good.size else math.inf,
                    "failure_rate": float(1 - ok.mean()),
                    "median_tv": float(np.median(res["control_tv_per_s"][m])),
                    "tilt_p95_deg": _median(res.get("tilt_sp_p95_deg", nan)[m]),
                    "peak_hz": _median(res.get("peak_hz", nan)[m]),
                    "peak_ratio": _median(res.get("peak_ratio", nan)[m]),
                    "gains": {k: float(res[f"gain_{k}"][m][0]) for k in GAIN_COLS
                              if np.isfinite(res[f"gain_{k}"][m][0])}})
    return out


def summary_table(rows: list[dict]) -> str:
    """The figures per gain point; with an estimator in the campaign (the position given differs
    from the truth) the RMS on the position given too, which `tune` ranks by."""
    given = any(r.get("p95_given_cm", r["p95_cm"]) != r["p95_cm"] for r in rows)
    head = (f"{'controller':<10} {'gains':<44} {'flights':>7} {'median':>8} {'p95':>8} {'worst':>8} {'fail':>6} "
            f"{'TV/s':>7} {'tilt95':>7} {'peak':>13}")
    if given:
        head += f" {'given: median':>14} {'p95':>8} {'worst':>8}"
    lines = [head]
    for r in rows:
        g = ", ".join(f"{k}={v:g}" for k, v in r["gains"].items()) or "default"
        peak = f"{r['peak_ratio']:>5.0f}x@{r['peak_hz']:.2f}Hz" if math.isfinite(r["peak_ratio"]) else "-"
        lines.append(f"{r['controller']:<10} {g[:44]:<44} {r['flights']:>7} {r['median_cm']:>6.2f}cm {r['p95_cm']:>6.2f}cm "
                     f"{r['worst_cm']:>6.1f}cm {r['failure_rate'] * 100:>5.1f}% {r['median_tv']:>7.1f} "
                     f"{r['tilt_p95_deg']:>5.1f}deg {peak:>13}"
                     + (f" {r['median_given_cm']:>12.2f}cm {r['p95_given_cm']:>6.2f}cm {r['worst_given_cm']:>6.1f}cm"
                        if given else ""))
    lines.append("(RMS error of the true position; medians over the flights: TV/s the control's total variation, "
                 "tilt95 the tilt setpoint's p95, peak the strongest 0.5-3 Hz line of u over the band's median level"
                 + ("; given: the RMS error of the position the node is given, the estimate, as PX4 scores its own "
                    "controller" if given else "") + ")")
    return "\n".join(lines)


TIE_RESAMPLES = 500  # bootstrap resamples of the flights for the p95's standard error


def tune(rows: list[dict], tv_max: float, tilt_p95_max_deg: float = math.inf,
         peak_ratio_max: float = math.inf, res: dict | None = None) -> dict | None:
    """The STSMC gain point with the best p95 error among those that fly every flight within the
    oscillation bounds: the median total variation, tilt-setpoint p95 and 0.5-3 Hz peak ratio (a
    bound left infinite bounds nothing; a figure the results lack fails a finite bound).

    With the flights (res), the one-standard-error rule (Hastie, Tibshirani and Friedman, The
    Elements of Statistical Learning, 7.10): of the points whose p95 is within one standard error
    of the best's, the calmest (lowest tilt-setpoint p95). The error is that of the difference of
    the two p95s over the same drawn flights (a paired bootstrap): on the real-world
    campaign it is 2.5-3.1 cm, larger than the 0.4-2.7 cm that separated C 1 from C 0.5, which
    tilted 0.9 deg more on both seeds (docs/campaigns.md)."""
    def within(x, bound):
        return bound == math.inf or x <= bound  # NaN > bound and NaN <= bound are both False
    cands = [r for r in rows if r["controller"] == "stsmc" and r["failure_rate"] == 0 and r["median_tv"] <= tv_max
             and within(r["tilt_p95_deg"], tilt_p95_max_deg) and within(r["peak_ratio"], peak_ratio_max)]
    if not cands:
        return None
    # The p95 on the position the node is given: the estimator's slow error, common to every gain
    # point and invisible to all, would otherwise rank them (equal to the truth's without an estimator).
    def p95(r):
        return r.get("p95_given_cm", r["p95_cm"])
    best = min(cands, key=p95)
    best["tie_se_cm"], best["tied_with"] = 0.0, None
    if res is None or len(cands) == 1:
        return best
    key = "rms_given_m" if "rms_given_m" in res else "rms_error_m"
    by_flight = {}
    for r in cands:
        m = (res["controller"] == "stsmc") & (res["gain_point"] == r["gain_point"])
        v = np.full(int(res["flight"][m].max()) + 1, np.nan)
        v[res["flight"][m].astype(int)] = res[key][m]
        by_flight[r["gain_point"]] = v
    tied = []
    for r in cands:
        a, b = by_flight[r["gain_point"]], by_flight[best["gain_point"]]
        if r is best or a.size != b.size:
            continue
        ok = np.isfinite(a) & np.isfinite(b)
        k = int(ok.sum())
        if k < 20:
            continue
        ia = np.random.default_rng(0).integers(0, k, (TIE_RESAMPLES, k))  # the same answer for the same flights
        d = np.percentile(a[ok][ia], 95, axis=1) - np.percentile(b[ok][ia], 95, axis=1)
        se = float(np.std(d) * 100)
        if p95(r) - p95(best) <= se:
            tied.append((r, se))
    calm = min([(best, 0.0)] + tied, key=lambda t: (t[0]["tilt_p95_deg"] if math.isfinite(t[0]["tilt_p95_deg"])
                                                     else math.inf, p95(t[0])))
    pick, se = calm
    pick["tie_se_cm"], pick["tied_with"] = se, (None if pick is best else best)
    return pick


def tuned_config_text(best: dict, c: Campaign) -> str:
    """The gain point as a configuration: c1, C, lead_s and beta on x and y, z the shipped default's
    (as the campaign flew them)."""
    g = dict(best["gains"])
    d = ControlConfig()
    lines = [f"# from `clover-stsmc campaign --tune {c.source}`: p95 {best['p95_cm']:.2f} cm, median "
             f"{best['median_cm']:.2f} cm (on the position given: {best['p95_given_cm']:.2f}, "
             f"{best['median_given_cm']:.2f} cm), TV {best['median_tv']:.1f}/s, tilt-setpoint p95 {best['tilt_p95_deg']:.1f} deg, "
             f"0.5-3 Hz peak {best['peak_ratio']:.1f}x over {best['flights']} flights"
             + ("; the calmest within one standard error of the best p95" if best.get("tied_with") else ""),
             "control:"]
    if "L" in g:
        lines.append(f"  disturbance_rate_bound_mps3: {g.pop('L'):g}")
    for key, field_name in (("c1", "c1"), ("C", "sta_rate_bound_mps3"), ("lead_s", "inner_loop_lead_s"), ("beta", "sta_linear_beta")):
        if key in g:
            z = getattr(d, field_name)
            z = best["gains"].get("L", d.disturbance_rate_bound_mps3[2]) if z is None else z[2]
            v = g.pop(key)
            lines.append(f"  {field_name}: [{v:g}, {v:g}, {z:g}]")
    if g:
        lines.append("  gains: {" + ", ".join(f"{k}: {v:g}" for k, v in g.items()) + "}")
    return "\n".join(lines) + "\n"
