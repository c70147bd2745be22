"""MAVLink 2 signing between the node and the simulated PX4: signed flights fly, the rest is refused."""

import os
import time
from dataclasses import replace

import pytest
from pymavlink import mavutil

from clover_stsmc.cli import main
from clover_stsmc.config import Config
from clover_stsmc.errors import UserError
from clover_stsmc.node import run
from clover_stsmc.node.mission import Mission
from clover_stsmc.signing import load_key, new_key
from tests.fault_matrix import record
from tests.sitl_helpers import free_udp_port, running_sitl


def test_key_files(tmp_path):
    k = new_key(tmp_path / "k")
    assert len(k) == 32 and load_key(tmp_path / "k") == k
    assert oct((tmp_path / "k").stat().st_mode & 0o777) == "0o600"
    with pytest.raises(UserError, match="exists"):
        new_key(tmp_path / "k")
    (tmp_path / "open").write_text("secret phrase\n")
    os.chmod(tmp_path / "open", 0o644)
    with pytest.raises(UserError, match="readable by others.*chmod 600"):
        load_key(tmp_path / "open")
    os.chmod(tmp_path / "open", 0o600)
    assert len(load_key(tmp_path / "open")) == 32  # a passphrase: its SHA-256
    with pytest.raises(UserError, match="no such file"):
        load_key(tmp_path / "missing")


def test_cli_makes_a_key(tmp_path, capsys):
    assert main(["signing-key", "new", str(tmp_path / "key")]) == 0
    assert load_key(tmp_path / "key")


def test_a_signed_flight_flies(tmp_path):
    new_key(tmp_path / "k")
    cfg = Config()
    cfg = replace(cfg, node=replace(cfg.node, pose="sitl", signing_key=str(tmp_path / "k")))
    r = run.lockstep(cfg, Mission("hover", altitude_m=1.0, duration_s=2.0), tmp_path / "f.csv")
    assert r.exit_code == 0
    assert r.server.mav.signing.goodsig_count > 100 and r.server.mav.signing.badsig_count == 0


def _unsigned_client(port, key=None):
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    if key is not None:
        c.setup_signing(key, sign_outgoing=True)
    return c


@pytest.mark.parametrize("who", ["unsigned", "wrong key"])
def test_unsigned_or_wrongly_signed_commands_are_refused(tmp_path, who):
    key = new_key(tmp_path / "k")
    port = free_udp_port()
    with running_sitl(remote_port=port, client=False, signing_key=key) as (_, srv):
        c = _unsigned_client(port, None if who == "unsigned" else bytes(32))
        c.recv_msg()
        t0 = time.monotonic()
        while c.recv_match(blocking=True, timeout=0.2) is None and time.monotonic() - t0 < 5:
            pass  # learn where the autopilot is
        deadline = time.monotonic() + 3
        acks = 0
        while time.monotonic() < deadline:
            c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # arm
            c.mav.set_attitude_target_send(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.6)
            m = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
            acks += m is not None
        armed = srv.ap.armed
        c.close()
    ok = acks == 0 and not armed and srv.setpoints == 0 and srv.bad_packets > 0
    assert record(f"{who} arm + setpoints to a signing autopilot", "refused: no ACK, not armed, no setpoint",
                  f"{acks} acks, armed {armed}, {srv.setpoints} setpoints, {srv.bad_packets} dropped", ok)
