"""The node and the campaign batch fly one flight core (control/flight_core.py).

A flight flown by the node in lockstep with the sitl/ autopilot (real UDP on loopback), with a
pose blackout and a jump in the pose stream that forces a resync, is recorded at the core's
boundary (every pose with its capture stamp, every control tick's attitude, reference and the
state machine's gating) and flown again by campaign.batch.Fleet, the class `fly` runs N vehicles
with, for two vehicles at once: the setpoints agree to 1e-9, and in FLY the campaign's own
gating (airborne, armed long ago) gives the same as the node's state machine.
"""

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from clover_stsmc.campaign.batch import Fleet
from clover_stsmc.config import Config, NodeConfig, build_controller, with_overrides
from clover_stsmc.control import flight_core as FC
from clover_stsmc.control.controller import Reference
from clover_stsmc.node import flight
from clover_stsmc.node.mission import Mission
from clover_stsmc.node.run import lockstep

MISSION = Mission("helix", radius_m=0.5, pitch_m=0.05, omega_rad_s=0.6, altitude_m=1.5, duration_s=10.0)
CFG = Config(node=NodeConfig(pose="sitl"))
BLACKOUT_S = 0.45  # beyond pose_coast_s (0.25), short of pose_timeout_s (1 s)
JUMP_M = 0.4  # beyond resync_m (0.25)


class Gaps:
    """The node's pose source with a blackout and a step in x, both in FLY: a fault injection into
    the stream the node reads, the autopilot and its ground truth stay the real sitl ones."""

    def __init__(self, pose, node_ref):
        self.inner, self.node_ref, self.name = pose, node_ref, pose.name
        self.t_fly = None

    def poll(self, now):
        ms = self.inner.poll(now)
        node = self.node_ref[0]
        if node is None or node.state != flight.FLY:
            return ms
        self.t_fly = self.t_fly if self.t_fly is not None else now
        t = now - self.t_fly
        if 2.0 <= t < 2.0 + BLACKOUT_S:
            return []
        if t >= 4.0:
            ms = [replace(m, pos_ned_m=(m.pos_ned_m[0] + JUMP_M,) + tuple(m.pos_ned_m[1:])) for m in ms]
        return ms

    def close(self):
        self.inner.close()


def _recording_core(events):
    """flight_core as the node sees it, each call recorded (arrays copied) and passed on."""
    def start(ctrl, t_s, pos):
        events.append(("start", t_s, np.array(pos, float)))
        return FC.start(ctrl, t_s, pos)

    def measure(core, gains, t_s, pos, valid, frozen, p):
        events.append(("measure", t_s, np.array(pos, float), bool(np.asarray(frozen)[0])))
        return FC.measure(core, gains, t_s, pos, valid, frozen, p)

    def take_off_from(core, ctrl):
        events.append(("take_off", float(ctrl.limits.hover_thrust[0]), float(ctrl.limits.tilt_max_rad[0])))
        return FC.take_off_from(core, ctrl)

    def control(core, ctrl, now, ref, yaw, gating, attitude, dt_s, p):
        core, out = FC.control(core, ctrl, now, ref, yaw, gating, attitude, dt_s, p)
        events.append(("control", now, Reference(ref.pos_m.copy(), ref.vel_mps.copy(), ref.acc_mps2.copy()),
                       float(yaw[0]), FC.Gating(*(np.array(g) for g in gating)),
                       FC.Attitude(attitude.q.copy(), attitude.fresh.copy()), dt_s, out.q[0].copy(),
                       float(out.thrust[0]), int(core.resyncs[0]), float(now - core.last_meas_t_s[0])))
        return core, out

    ns = {k: getattr(FC, k) for k in dir(FC) if not k.startswith("__")}
    ns.update(start=start, measure=measure, take_off_from=take_off_from, control=control)
    return SimpleNamespace(**ns)


@pytest.fixture(scope="module")
def node_flight(tmp_path_factory):
    events, node_ref = [], [None]
    mp = pytest.MonkeyPatch()
    real_init = flight.Node.__init__

    def init(self, cfg, link, pose, *a, **k):
        real_init(self, cfg, link, Gaps(pose, node_ref), *a, **k)
        node_ref[0] = self
    mp.setattr(flight.Node, "__init__", init)
    mp.setattr(flight, "FC", _recording_core(events))
    try:
        r = lockstep(CFG, MISSION, tmp_path_factory.mktemp("core") / "f.csv")
    finally:
        mp.undo()
    return r, events, node_ref[0]


def _replay(events, node, n=2, campaign_gating_in_fly=False):
    """The recorded flight through the batch's Fleet for n identical vehicles; the setpoints per tick."""
    take_off = next(e for e in events if e[0] == "take_off")
    # the node's own control configuration (the dry run gave it the simulated airframe's drag)
    cc = with_overrides(node.cfg.control, limits=replace(CFG.control.limits, tilt_max_deg=np.degrees(take_off[2])))
    ctrl = build_controller(cc, n, node.controller_name, hover_thrust=take_off[1])
    fleet, rows, fly_ticks = None, [], []
    tile = lambda a: np.repeat(np.asarray(a, float)[None], n, axis=0)  # noqa: E731
    yes = np.ones(n, dtype=bool)
    for e in events:
        if e[0] == "start":
            fleet = Fleet(ctrl, tile(e[2][0]), node.stats.period_s, e[1], CFG.node)
        elif e[0] == "measure":
            fleet.measure(np.full(n, e[1]), tile(e[2][0]), yes, np.full(n, e[3]))
        elif e[0] == "take_off":
            FC.take_off_from(fleet.core, ctrl)
        else:
            _, now, ref, yaw, gating, att, dt_s, q, thrust, _, _ = e
            ref_n = Reference(tile(ref.pos_m[0]), tile(ref.vel_mps[0]), tile(ref.acc_mps2[0]))
            fly = campaign_gating_in_fly and not gating.frozen[0] and gating.flying[0] and \
                now - gating.t_armed_s[0] > FC.THRUST_RAMP_S
            g = None if fly else FC.Gating(*(np.repeat(a, n) for a in gating))
            out = fleet.control(now, ref_n, np.full(n, yaw), tile(att.q[0]), np.repeat(att.fresh, n), gating=g)
            rows.append((out.q.copy(), out.thrust.copy(), q, thrust))
            fly_ticks.append(fly)
    return rows, fly_ticks


def test_the_flight_had_a_take_off_a_blackout_and_a_resync(node_flight):
    r, events, node = node_flight
    assert r.exit_code == 0 and r.state == flight.DONE, r.reason
    ctl = [e for e in events if e[0] == "control"]
    ages = np.array([e[10] for e in ctl])
    assert ages.max() > BLACKOUT_S - 0.05  # the observer coasted through the blackout
    assert ages.max() < CFG.node.pose_timeout_s  # and the node never handed over for it
    assert ctl[-1][9] >= 1  # the jump restarted the observer
    assert any(e[4].frozen[0] for e in ctl) and any(not e[4].frozen[0] for e in ctl)  # ground and air
    assert node.last_sp[1] == pytest.approx(ctl[-1][8], abs=0.0)  # what the core gave is what was sent


def test_the_batch_flies_the_nodes_setpoints_to_1e9(node_flight):
    _, events, node = node_flight
    rows, _ = _replay(events, node)
    assert len(rows) > 1000
    q_b = np.array([row[0] for row in rows])  # (T, 2, 4)
    thr_b = np.array([row[1] for row in rows])
    q_n = np.array([row[2] for row in rows])
    thr_n = np.array([row[3] for row in rows])
    for k in range(2):
        np.testing.assert_allclose(q_b[:, k], q_n, rtol=0, atol=1e-9)
        np.testing.assert_allclose(thr_b[:, k], thr_n, rtol=0, atol=1e-9)


def test_in_flight_the_campaigns_gating_is_the_nodes(node_flight):
    _, events, node = node_flight
    rows, fly = _replay(events, node, campaign_gating_in_fly=True)
    assert sum(fly) > 500
    err = max(max(np.abs(row[0][0] - row[2]).max(), abs(row[1][0] - row[3])) for row in rows)
    assert err < 1e-9, err
