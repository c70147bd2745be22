"""Generate the reference tables of docs/reference/ from the code, and check that they are current.

    python scripts/gen_reference.py            # rewrite the generated sections in place
    python scripts/gen_reference.py --check    # exit 1 and name the stale sections, write nothing

What it reads:

* the commands and flags: the argparse parsers of ``clover_stsmc.cli.build_parser()`` (every
  subcommand, ``map``'s own subcommands) and ``sitl.__main__.build_parser()`` for ``sitl``;
* the configuration keys and their defaults: the frozen dataclasses of ``clover_stsmc/config.py``
  (``Config`` and what it nests, ``PidGains`` of ``control/pid.py``), the allowed values from the
  calls of ``config.py``'s ``parse_*`` functions (``f.number(key, default, lo, hi)`` and the like),
  and the meaning from ``KEY_MEANINGS`` below, else the comment beside the field in the source;
* the flight log's columns: ``clover_stsmc.node.log.COLUMNS``, with ``COLUMN_MEANINGS`` below;
* the exit codes: ``clover_stsmc.node.flight.EXIT_*`` and ``errors.UserError.exit_code``.

A generated section sits between ``<!-- generated: NAME -->`` and ``<!-- end generated: NAME -->``
in its page; everything outside those lines is written by hand. ``tests/test_docs.py`` fails when a
committed section differs from what this script generates now: run it and commit the pages.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

UNDESCRIBED = "(not described: add it to scripts/gen_reference.py)"

# ---------------------------------------------------------------------------------------------
# Configuration keys: what each means, where the comment in config.py is missing or long.
KEY_MEANINGS = {
    "control.controller": "the position controller: `stsmc` (the observer and super-twisting law) or `pid` (PX4's "
                          "cascade, for comparison)",
    "control.rate_hz": "the control loop's rate, Hz",
    "control.disturbance_rate_bound_mps3": "L: the bound on the disturbance's rate per axis; sizes the observer's "
                                           "gains (λ1 = 2 L^⅓, λ2 = 2.12 L^⅔, λ3 = 1.1 L)",
    "control.disturbance_bound_mps2": "D: the bound on the disturbance; the law's integral is held within D, the "
                                      "observer's disturbance within 2 D",
    "control.position_noise_m": "the position measurement's expected std; widens the observer's smoothing",
    "control.smoothing": "the observer's disturbance channel: `sat` (sat(e/ε)) or `sign`",
    "control.cancel_observer_injection": "the paper's eq. (28) term that cancels the observer's injection in the "
                                         "control; off: less chattering for a little tracking",
    "control.c1": "the sliding surface's slope per axis, 1/s: the position bandwidth once s = 0",
    "control.sta_rate_bound_mps3": "C: the perturbation rate the super-twisting terms are sized for "
                                   "(k1 = 1.5 √C, k2 = 1.1 C); null: C = L, the paper's",
    "control.inner_loop_lead_s": "τ: the super-twisting terms act on s predicted this far ahead (PX4's attitude "
                                 "loop); 0 on an axis: the paper's law",
    "control.sta_linear_beta": "β: the generalized super-twisting's linear terms beyond |σ| = 1/β² (a far-off "
                               "vehicle's pull); 0: none",
    "control.sta_boundary_m_s": "both super-twisting terms linear inside |σ| below this (m/s), so their small-signal "
                                "gain is finite; 0: the plain law",
    "control.adaptive_rate_bound_max_mps3": "the ceiling L may rise to on a clean pose whose disturbance moves fast "
                                            "(gusts on motion capture); null: fixed L",
    "control.adaptive_sta_rate_bound_max_mps3": "the ceiling C rises to with L, at the same fraction; null: fixed C",
    "control.drag_per_s": "the airframe's linear drag per unit mass (1/s per axis) the observer predicts with; "
                          "null: a dry run or campaign takes the simulated airframe's, a real flight none "
                          "(`clover-stsmc design` fits it)",
    "control.eps_per_white_noise": "on a noisy pose, the observer's sat() width = this × the innovations' white "
                                   "part, per axis; 0: the configured width always",
    "control.smoothing_min_m": "the least width of the observer's sat() per axis, m",
    "control.gains": "explicit gains over the designed ones, each a number or [x, y, z]: `lambda1` `lambda2` "
                     "`lambda3` `k1` `k2` `eps_m` `boundary_m_s`; any of λ or k fixes the gains (no adaptation)",
    "control.limits.tilt_max_deg": "the decoupling's tilt limit (PX4's MPC_TILTMAX_AIR, read from PX4 when it "
                                   "answers)",
    "control.limits.thr_min": "the least normalized thrust (MPC_THR_MIN)",
    "control.limits.thr_max": "the most normalized thrust (MPC_THR_MAX)",
    "control.limits.thr_xy_margin": "the thrust kept for the horizontal when the vertical saturates (MPC_THR_XY_MARG)",
    "control.limits.hover_thrust": "the hover throttle when PX4 does not give MPC_THR_HOVER (refined in flight)",
    "node.connection": "PX4's MAVLink connection: `udpin:HOST:PORT`, `udpout:HOST:PORT`, `tcp:HOST:PORT`, "
                       "`serial:DEVICE:BAUD`, or a bare device; the Clover: `serial:/dev/ttyAMA0:921600`",
    "node.system_id": "the node's own MAVLink system id",
    "node.component_id": "the node's MAVLink component id (191: MAV_COMP_ID_ONBOARD_COMPUTER)",
    "node.target_system": "the PX4 system id to fly; 0: the first PX4 autopilot that heartbeats",
    "node.pose": "the position source: `mavlink` (PX4's LOCAL_POSITION_NED), `aruco` (the camera over the map), "
                 "`sitl` (a dry run's truth)",
    "node.pose_coast_s": "a pose older than this: the observer coasts on its model, the integrators held",
    "node.pose_timeout_s": "a pose older than this: hand over to PX4 (`on_pose_loss`)",
    "node.on_pose_loss": "what PX4 is handed on pose loss: `land` (AUTO.LAND) or `hold` (AUTO.LOITER, AUTO.LAND "
                         "if PX4 refuses it)",
    "node.resync_m": "an innovation beyond this restarts the observer at the measurement",
    "node.pose_velocity_blend_rad_s": "`pose: mavlink`: PX4's position blended with its velocity, crossing over "
                                      "here (rad/s); 0: the position as published",
    "node.oscillation_tilt_rms_deg": "the oscillation guard: a tilt setpoint whose 0.5–3 Hz RMS stays above this "
                                     "for 2 s backs the gains off, 3 s more hands over to AUTO.LOITER; 0: off",
    "node.heartbeat_timeout_s": "nothing from PX4 for this long: the link is lost",
    "node.preflight_timeout_s": "how long the node waits for PX4's heartbeat and the pre-flight checks",
    "node.min_battery_pct": "the pre-flight refuses below this charge",
    "node.max_preflight_tilt_deg": "the pre-flight refuses a vehicle tilted more than this",
    "node.preroll_s": "setpoints streamed before OFFBOARD is asked for",
    "node.land_timeout_s": "how long the node waits for PX4 to land and disarm",
    "node.log_dir": "the folder of the flight logs",
    "node.signing_key": "a MAVLink 2 signing key file (mode 600); unsigned traffic is then refused",
    "node.sitl_pose_noise_m": "`pose: sitl`: white noise on the simulator's truth, m",
    "node.sitl_pose_latency_s": "`pose: sitl`: its latency, s",
    "node.sitl_pose_rate_hz": "`pose: sitl`: its rate, Hz",
    "vision.map": "the marker map: a `.yaml`, a Clover `.txt`, or a shipped one by name (`map`, `cmit`)",
    "vision.dictionary": "the ArUco dictionary of a Clover `.txt` map, which cannot name it (default DICT_4X4_250)",
    "vision.camera": "`/dev/video0`, `gst:PIPELINE`, a video file, an image folder, or `sitl:HOST:PORT`",
    "vision.camera_info": "the ROS camera_info YAML; null: the Clover 4.2 camera's",
    "vision.rescale_camera_info": "fit a calibration of another size (same aspect) to the frames",
    "vision.width": "the frame width asked of the camera, px",
    "vision.height": "the frame height asked of the camera, px",
    "vision.fps": "the frame rate asked of the camera",
    "vision.extrinsics": "base_link → camera optical frame as the Clover's launch files give it: x y z (m) yaw "
                         "pitch roll (rad); the default looks down, cable backward",
    "vision.known_tilt": "roll and pitch from PX4's attitude: `auto` (below two markers), `always`, `never`",
    "vision.max_reprojection_px": "a pose whose RMS reprojection error is above this is refused",
    "vision.max_speed_mps": "a pose that jumps faster than this is refused",
    "vision.corner_refinement": "the detector's corner refinement: `contour`, `subpix`, `none`, `apriltag`",
    "vision.forward_to_px4": "send each camera pose to PX4 as VISION_POSITION_ESTIMATE",
}

# Flags whose help text is empty, by command and flag (or positional's dest): what they do.
FLAG_MEANINGS = {
    ("sim", "--scenario"): "the paper's Section VII helix",
    ("sim", "--seed"): "the position noise's seed",
    ("sim", "--no-figures"): "metrics only",
    ("sim", "--quiet"): "no progress bar, no summary lines",
    ("fly", "--controller"): "the position controller (default: the configuration's, else stsmc)",
    ("fly", "--trajectory"): "the trajectory to fly (default helix)",
    ("fly", "--radius-m"): "helix and circle radius, figure-eight half-width (default 1)",
    ("fly", "--omega-rad-s"): "angular rate along the trajectory (default 0.5)",
    ("fly", "--duration-s"): "how long the trajectory is flown (default 30)",
    ("fly", "--quiet"): "no live status line and no transition lines; the closing summary still prints",
    ("map generate", "--rows"): "rows of markers",
    ("map generate", "--cols"): "markers per row",
    ("map generate", "--first-id"): "the first marker's id",
    ("map generate", "--dictionary"): "the ArUco dictionary the markers are printed in",
    ("map convert", "src"): "the map to read (.txt or .yaml, or a shipped name)",
    ("map convert", "out"): "the map to write: .yaml, or .txt for the Clover's format",
    ("map check", "src"): "the map to check",
    ("map render", "src"): "the map to render",
    ("map render", "--dpi"): "the printable's resolution, 10..1200",
    ("signing-key", "action"): "`new`: make a key",
    ("signing-key", "path"): "the key file to write",
    ("campaign", "--backend"): "`local`: a process pool; `ray`: a Ray cluster (`pip install 'clover-stsmc[ray]'`)",
    ("campaign", "--quiet"): "no progress bar",
    ("sitl", "--duration-s"): "stop after this long of simulated time (default: until Ctrl-C)",
}

# Allowed values the parse_* calls do not spell out.
ALLOWED = {
    "control.gains": "a mapping of those keys",
    "vision.extrinsics": "[x, y, z, yaw, pitch, roll], finite",
}

# The flight log's columns: a pattern ({a} an axis) and what it holds.
COLUMN_MEANINGS = {
    "t_s": "the node's clock at this tick, s",
    "state": "the node's state (WAIT_LINK … DONE, DESCEND)",
    "mode": "PX4's mode from its HEARTBEAT",
    "armed": "1 when PX4 is armed",
    "ref_{a}_m": "the reference position, NED, m",
    "ref_v{a}_mps": "the reference velocity, NED, m/s",
    "meas_{a}_m": "the latest pose, NED, m (for `pose: mavlink` as PX4 published it)",
    "pose_age_s": "the latest pose's age, s",
    "est_{a}_m": "the observer's position estimate, m",
    "est_v{a}_mps": "the observer's velocity estimate, m/s",
    "dist_{a}_mps2": "the observer's disturbance estimate ξ̂, m/s²",
    "s_{a}": "the sliding variable, m/s",
    "u_cmd_{a}_mps2": "the virtual acceleration the law asked for, m/s²",
    "u_{a}_mps2": "the virtual acceleration after the tilt and thrust limits, m/s²",
    "roll_sp_rad": "the roll setpoint sent, rad",
    "pitch_sp_rad": "the pitch setpoint sent, rad",
    "yaw_sp_rad": "the yaw setpoint sent, rad",
    "roll_rad": "PX4's roll (ATTITUDE), rad",
    "pitch_rad": "PX4's pitch, rad",
    "attitude_age_s": "the age of PX4's attitude, s",
    "thrust_sp": "the normalized thrust sent, 0–1",
    "hover_thrust": "the hover thrust the node believes in (refined in flight)",
    "streaming": "1 when the node sent a setpoint this tick",
    "loop_dt_s": "the period since the last tick, s",
    "overrun": "overruns counted so far (ticks that started late)",
    "resyncs": "observer restarts so far (`node.resync_m`)",
    "osc_rms_rad": "the oscillation guard's 0.5–3 Hz tilt-setpoint RMS, rad",
    "osc_level": "the guard's level: 0 calm, 1 backed off, 2 handed over",
    "event": "what happened this tick, in words (a transition, a back-off, the camera taking over)",
}

# Exit codes: the constant, and what it means.
EXIT_MEANINGS = {
    "EXIT_OK": "the mission was flown and PX4 landed and disarmed; also a Ctrl-C or SIGTERM in the air, landed "
               "through AUTO.LAND",
    "EXIT_FAILED": "the flight failed: a pre-flight refusal, PX4 refusing OFFBOARD or arming, pose loss, the "
                   "oscillation guard's hand-over, the estimate stopped; the reason is the last line",
    "BAD_INPUT": "bad input: a flag, a configuration, map, mission or image file; one line names it. Nothing "
                 "started",
    "EXIT_PILOT": "the pilot took over (a mode switch): the node stopped streaming at once",
    "EXIT_LINK": "the link to PX4 was lost, or PX4 rebooted: the node stopped and never re-arms",
    "EXIT_DESCENDED": "landed by the node's own blind descent (PX4 refused or ignored AUTO.LAND, or the estimate "
                      "was stopped and PX4 would not land)",
    "EXIT_INTERRUPTED": "Ctrl-C or SIGTERM before take-off: disarmed, stopped",
}


# ---------------------------------------------------------------------------------------------
def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _fmt_value(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}" if math.isfinite(v) else str(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_fmt_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{}" if not v else "{" + ", ".join(f"{k}: {_fmt_value(x)}" for k, x in v.items()) + "}"
    return str(v)


# ---------------------------------------------------------------------------------------------
# Commands
def _flag_row(a: argparse.Action, command: str = "") -> list[str] | None:
    if a.help == argparse.SUPPRESS or isinstance(a, argparse._HelpAction):
        return None
    if a.option_strings:
        name = ", ".join(f"`{o}`" for o in a.option_strings)
    else:
        name = f"`{a.metavar or a.dest.upper()}`" if not a.choices else f"`{a.dest}`"
    if isinstance(a, (argparse._StoreTrueAction, argparse._StoreConstAction, argparse._VersionAction,
                      argparse._StoreFalseAction)):
        value = ""
    elif a.choices:
        value = " \\| ".join(f"`{c}`" for c in a.choices)
    elif a.metavar:
        value = f"`{a.metavar}`"
    else:
        value = f"`{a.dest.upper()}`" if a.option_strings else ""
    if a.nargs in ("*", "+") or isinstance(a, argparse._AppendAction):
        value += " (repeatable)"
    if isinstance(a, (argparse._StoreTrueAction, argparse._StoreFalseAction, argparse._StoreConstAction,
                      argparse._VersionAction)) or a.default in (None, argparse.SUPPRESS):
        default = ""
    elif isinstance(a.default, list) and not a.default:
        default = ""
    else:
        default = f"`{_fmt_value(a.default)}`"
    required = " **required**" if a.required and a.option_strings else ""
    help_ = (a.help or "").strip().replace("%%", "%") or FLAG_MEANINGS.get(
        (command, a.option_strings[-1] if a.option_strings else a.dest), "")
    return [name, value, default, _cell(help_) + required]


def _flag_table(parser: argparse.ArgumentParser, command: str = "") -> list[str]:
    rows = [r for a in parser._actions if not isinstance(a, argparse._SubParsersAction)
            for r in [_flag_row(a, command)] if r]
    if not rows:
        return ["(no flags of its own)", ""]
    out = ["| flag | value | default | what it does |", "| --- | --- | --- | --- |"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out + [""]


def _subparsers(parser):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            helps = {ca.dest: ca.help for ca in a._choices_actions}
            return [(name, p, helps.get(name, "")) for name, p in a.choices.items()]
    return []


def _usage_line(parser: argparse.ArgumentParser) -> str:
    return " ".join(parser.format_usage().split())[len("usage: "):]


def commands_section() -> str:
    os.environ.pop("CLOVER_STSMC_LOG_LEVEL", None)  # its default shows in --log-level's
    from clover_stsmc.cli import build_parser
    from sitl.__main__ import build_parser as sitl_parser

    root = build_parser()
    out = ["## Global flags", "", "Given before the command: `clover-stsmc -v fly …`.", ""]
    out += _flag_table(root)
    for name, p, help_ in _subparsers(root):
        if name == "sitl":
            p = sitl_parser("clover-stsmc sitl")
        out += [f"## `clover-stsmc {name}`", "", _cell(help_[:1].upper() + help_[1:]) + "."]
        if p.description and p.description != help_:
            out += ["", " ".join(p.description.split())]
        out += ["", "```text", _usage_line(p), "```", ""]
        out += _flag_table(p, name)
        for sub_name, sp, sub_help in _subparsers(p):
            out += [f"### `clover-stsmc {name} {sub_name}`", "", _cell(sub_help[:1].upper() + sub_help[1:]) + ".",
                    "", "```text", _usage_line(sp), "```", ""]
            out += _flag_table(sp, f"{name} {sub_name}")
    return "\n".join(out).rstrip() + "\n"


# ---------------------------------------------------------------------------------------------
# Configuration
def _field_comments(cls) -> dict[str, str]:
    """The comment beside each field of a dataclass (inline), else the comment block just above it."""
    src, _ = inspect.getsourcelines(cls)
    out, block, last_block = {}, [], ""
    for line in src:
        s = line.strip()
        if s.startswith("#"):
            block.append(s.lstrip("# ").rstrip())
            continue
        m = re.match(r"(\w+)\s*:\s*[^=]+=.*?(?:#\s*(.*))?$", s)
        if m and not s.startswith(("def ", "@", "class ")):
            name = m.group(1)
            if block:
                last_block = " ".join(block)
            text = (m.group(2) or " ".join(block)).strip()
            if not text and name in last_block:
                # A field the comment above a neighbour names: the sentence that names it.
                text = next((sent for sent in re.split(r"(?<=[.;])\s+", last_block) if name in sent), "")
                text = text.split(name, 1)[1].lstrip(" :").removeprefix("is ") if text else ""
            out[name] = text
        block = []
    return out


def _first_sentence(text: str) -> str:
    m = re.match(r"(.+?[.;])(\s|$)", text)
    return (m.group(1) if m else text).rstrip(".;")


def _allowed_from_parsers() -> dict[str, str]:
    """key -> allowed values, read from the parse_* functions of config.py."""
    import clover_stsmc.config as C

    tree = ast.parse(Path(C.__file__).read_text())
    sections = {"parse_vision": {"f": "vision"}, "parse_node": {"f": "node"},
                "parse_control": {"f": "control", "lim_f": "control.limits"}}
    out = {}

    def const(node):
        try:
            return ast.literal_eval(node)
        except ValueError:
            if isinstance(node, ast.Name) and hasattr(C, node.id):
                return getattr(C, node.id)
            return None

    def interval(lo, hi, lo_open, integer):
        if lo is None and hi is None:
            return ""
        kind = "an integer" if integer else "a number"
        lo_s = "" if lo is None else f"{'(' if lo_open else '['}{_fmt_value(lo)}"
        hi_s = "∞)" if hi is None else f"{_fmt_value(hi)}]"
        return f"{kind} in {lo_s or '(−∞'}, {hi_s}"

    for fn in tree.body:
        if not isinstance(fn, ast.FunctionDef) or fn.name not in sections and fn.name != "_optional_vector3":
            continue
        receivers = sections.get(fn.name, {})
        for call in ast.walk(fn):
            if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute)):
                continue
            recv = call.func.value.id if isinstance(call.func.value, ast.Name) else None
            if recv not in receivers or not call.args or not isinstance(call.args[0], ast.Constant):
                continue
            key = f"{receivers[recv]}.{call.args[0].value}"
            kw = {k.arg: const(k.value) for k in call.keywords}
            args = [const(a) for a in call.args[2:4]]
            lo = args[0] if len(args) > 0 else None
            hi = args[1] if len(args) > 1 else None
            kind = call.func.attr
            if kind == "number":
                out[key] = interval(lo, hi, kw.get("lo_open", False), kw.get("integer", False))
            elif kind == "vector3":
                out[key] = "a number or [x, y, z]" + (
                    f", each {interval(lo, hi, kw.get('lo_open', False), False)[len('a number '):]}"
                    if lo is not None or hi is not None else "")
            elif kind == "choice":
                choices = const(call.args[2]) if len(call.args) > 2 else None
                out[key] = " \\| ".join(f"`{c}`" for c in choices) if choices else ""
            elif kind == "boolean":
                out[key] = "`true` \\| `false`"
            elif kind == "text":
                out[key] = "text"
        # _optional_vector3(f, key, default): a per-axis bound that null switches off
        for call in ast.walk(fn):
            if isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id == "_optional_vector3" \
                    and len(call.args) >= 2 and isinstance(call.args[1], ast.Constant):
                out[f"{receivers.get('f', 'control')}.{call.args[1].value}"] = "a number or [x, y, z], each in (0, 1000]"
    return out


def _config_rows(obj, prefix: str, allowed: dict) -> list[list[str]]:
    rows = []
    comments = _field_comments(type(obj))
    for fl in dataclasses.fields(obj):
        if fl.name == "source":
            continue
        key = f"{prefix}.{fl.name}" if prefix else fl.name
        value = getattr(obj, fl.name)
        if dataclasses.is_dataclass(value):
            rows.append(("section", key, value))
            continue
        ok = ALLOWED.get(key) or allowed.get(key, "")
        if "None" in str(fl.type) and "null" not in ok:
            ok = (ok + ", or null") if ok else "null"
        meaning = KEY_MEANINGS.get(key) or _first_sentence(comments.get(fl.name, "")) or UNDESCRIBED
        rows.append(("key", key, [f"`{fl.name}`", f"`{_fmt_value(value)}`", ok, _cell(meaning)]))
    return rows


def _config_table(obj, prefix: str, allowed: dict, out: list[str]):
    rows = _config_rows(obj, prefix, allowed)
    keys = [r[2] for r in rows if r[0] == "key"]
    if keys:
        out += [f"### `{prefix}`", "", "| key | default | allowed | what it sets |", "| --- | --- | --- | --- |"]
        out += ["| " + " | ".join(r) + " |" for r in keys]
        out.append("")
    for kind, key, value in rows:
        if kind == "section":
            if type(value).__name__ == "PidGains":
                out += [f"### `{key}`", "",
                        "PX4's `mc_pos_control` gains for `controller: pid`, by PX4's parameter names, "
                        "PX4 v1.15's defaults; each a number ≥ 0.", "",
                        "| key | default |", "| --- | --- |"]
                out += [f"| `{fl.name}` | `{_fmt_value(getattr(value, fl.name))}` |" for fl in dataclasses.fields(value)]
                out.append("")
            else:
                _config_table(value, key, allowed, out)


def configuration_section() -> str:
    from clover_stsmc.config import Config

    allowed = _allowed_from_parsers()
    out: list[str] = []
    cfg = Config()
    for fl in dataclasses.fields(cfg):
        if fl.name != "source":
            _config_table(getattr(cfg, fl.name), fl.name, allowed, out)
    return "\n".join(out).rstrip() + "\n"


# ---------------------------------------------------------------------------------------------
# The flight log and the exit codes
def log_columns_section() -> str:
    from clover_stsmc.node.log import AXES, COLUMNS

    patterns = {}
    for pat in COLUMN_MEANINGS:
        if "{a}" in pat:
            for a in AXES:
                patterns[pat.format(a=a)] = pat
        else:
            patterns[pat] = pat
    groups: list[tuple[str, list[str]]] = []
    for c in COLUMNS:
        pat = patterns.get(c, c)
        if groups and groups[-1][0] == pat and "{a}" in pat:
            groups[-1][1].append(c)
        else:
            groups.append((pat, [c]))
    out = ["| column | what it holds |", "| --- | --- |"]
    for pat, cols in groups:
        out.append(f"| {', '.join(f'`{c}`' for c in cols)} | {_cell(COLUMN_MEANINGS.get(pat, UNDESCRIBED))} |")
    return "\n".join(out) + "\n"


def exit_codes_section() -> str:
    from clover_stsmc.errors import UserError
    from clover_stsmc.node import flight as F

    codes = {name: getattr(F, name) for name in dir(F) if name.startswith("EXIT_")}
    codes["BAD_INPUT"] = UserError.exit_code
    out = ["| exit | meaning |", "| --- | --- |"]
    for name, code in sorted(codes.items(), key=lambda kv: kv[1]):
        out.append(f"| {code} | {_cell(EXIT_MEANINGS.get(name, UNDESCRIBED))} |")
    return "\n".join(out) + "\n"


MISSION_MEANINGS = {
    "trajectory": "`helix`, `circle`, `figure8`, `hover` (centred on the take-off point) or `waypoints` (in the "
                  "map frame)",
    "radius_m": "the helix's or circle's radius; the figure-eight's half-width, m",
    "omega_rad_s": "the angular rate along the helix, circle or figure-eight, rad/s",
    "duration_s": "how long the trajectory is flown, s",
    "takeoff_speed_mps": "the climb's speed, m/s",
    "pitch_m": "the helix's climb per radian (the paper's b), m",
    "accel_mps2": "the waypoints' acceleration along each leg, m/s²",
    "hover_after_takeoff_s": "the hover at the take-off height before the trajectory starts, s",
}


def mission_section() -> str:
    from clover_stsmc.node.mission import TRAJECTORIES, Mission

    comments = _field_comments(Mission)
    out = ["| key | default | what it sets |", "| --- | --- | --- |"]
    for fl in dataclasses.fields(Mission):
        meaning = MISSION_MEANINGS.get(fl.name) or comments.get(fl.name) or UNDESCRIBED
        if fl.name == "trajectory":
            meaning = " \\| ".join(f"`{t}`" for t in TRAJECTORIES) + ": " + meaning.split(": ", 1)[-1] \
                if fl.name not in MISSION_MEANINGS else meaning
        out.append(f"| `{fl.name}` | `{_fmt_value(getattr(Mission(), fl.name))}` | {_cell(meaning)} |")
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------------------
SECTIONS = {
    "commands": ("docs/reference/commands.md", commands_section),
    "configuration": ("docs/reference/configuration.md", configuration_section),
    "log-columns": ("docs/reference/flight-log.md", log_columns_section),
    "exit-codes": ("docs/reference/flight-log.md", exit_codes_section),
    "mission": ("docs/reference/px4-interface.md", mission_section),
}


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- generated: {name} (scripts/gen_reference.py; do not edit by hand) -->", \
        f"<!-- end generated: {name} -->"


def committed(name: str, root: Path = ROOT) -> str | None:
    """The section as it stands in its page, or None when the page or its markers are missing."""
    path, _ = SECTIONS[name]
    begin, end = _markers(name)
    text = (root / path).read_text() if (root / path).exists() else ""
    if begin not in text or end not in text:
        return None
    return text.split(begin, 1)[1].split(end, 1)[0].strip("\n") + "\n"


def generate(name: str) -> str:
    return SECTIONS[name][1]()


def write(name: str, root: Path = ROOT) -> bool:
    """Put the generated section into its page; True when the page changed."""
    path, _ = SECTIONS[name]
    begin, end = _markers(name)
    p = root / path
    text = p.read_text()
    if begin not in text or end not in text:
        raise SystemExit(f"{path}: no '{begin}' … '{end}' lines to fill; add them where the table goes")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    new = f"{head}{begin}\n{generate(name)}{end}{tail}"
    if new != text:
        p.write_text(new)
        return True
    return False


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a section is stale; write nothing")
    args = ap.parse_args(argv)
    stale = []
    for name in SECTIONS:
        if args.check:
            if committed(name) != generate(name):
                stale.append(f"{SECTIONS[name][0]} ({name})")
        elif write(name):
            print(f"{SECTIONS[name][0]}: {name} rewritten")
    if stale:
        print("stale generated sections: " + ", ".join(stale) + "; run python scripts/gen_reference.py",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
