"""The link's receive path: MAVLink frames cut from the bytes as they come (whole, split across
reads, behind garbage, a marker byte inside other data), and what the node does not read dropped
undecoded, against the simulated PX4 over real UDP."""

from __future__ import annotations

import time

from clover_stsmc.node.link import HANDLED, Link, M, take_frames
from sitl_helpers import free_udp_port, running_sitl


def packed(*msgs, signing_key: bytes | None = None) -> bytes:
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    if signing_key is not None:
        mav.signing.secret_key = signing_key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 1
        mav.signing.timestamp = 1
    return b"".join(m.pack(mav) for m in msgs)


MSGS = (M.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
        M.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3),
        M.MAVLink_rc_channels_message(5, 8, *([1500] * 18), 255))


def decoded(frames) -> list:
    mav = M.MAVLink(None)
    return [mav.decode(f) for _, _, f in frames]


def test_whole_frames_are_cut_where_pymavlink_cuts_them():
    buf = bytearray(packed(*MSGS))
    got = take_frames(buf)
    assert [m for m, _, _ in got] == [M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_HEARTBEAT,
                                     M.MAVLINK_MSG_ID_RC_CHANNELS]
    assert all(s == 1 for _, s, _ in got) and not buf
    assert abs(decoded(got)[0].roll - 0.1) < 1e-6


def test_a_frame_split_across_reads_waits_for_its_rest():
    raw = packed(*MSGS)
    buf, got = bytearray(), []
    for k in range(0, len(raw), 7):  # a serial port hands over bytes wherever a read ends
        buf += raw[k:k + 7]
        got += take_frames(buf)
    assert [type(m).__name__ for m in decoded(got)] == [type(m).__name__ for m in MSGS]


def test_garbage_and_a_marker_byte_in_other_data_are_skipped():
    good = packed(MSGS[0])
    # a v2 marker with a plausible header whose CRC fails, then noise with both markers in it
    fake = bytearray(good)
    fake[-1] ^= 0xFF
    buf = bytearray(b"\x00\x11" + bytes(fake) + b"\xfe\x03\xfd\x01noise" + good)
    got = take_frames(buf)
    assert len(got) == 1 and abs(decoded(got)[0].pitch - 0.2) < 1e-6


def test_a_signed_frame_keeps_its_signature():
    raw = packed(MSGS[0], signing_key=b"k" * 32)
    got = take_frames(bytearray(raw + raw))
    assert len(got) == 2 and len(got[0][2]) == len(raw) == 10 + 16 + 2 + 13  # truncated payload, signature


def test_unread_telemetry_is_dropped_undecoded_and_still_keeps_the_link_alive():
    port = free_udp_port()
    with running_sitl(remote_port=port, client=False):
        link = Link(f"udpin:127.0.0.1:{port}")
        seen_all, seen_pos = set(), set()
        try:
            link.listen(lambda msg, now: seen_pos.add(msg.get_type()), ("LOCAL_POSITION_NED",))
            t0 = time.monotonic()
            while time.monotonic() - t0 < 2.0:
                link.poll(time.monotonic())
                time.sleep(0.01)
            assert link.target_system == 1 and link.tel.attitude_t > 0 and link.tel.mode != "UNKNOWN"
            assert link.skipped > 0  # RC_CHANNELS, HIGHRES_IMU, ... never decoded
            assert seen_pos <= set(HANDLED) | {"LOCAL_POSITION_NED"} and "LOCAL_POSITION_NED" in seen_pos
            # A listener that does not say what it reads (selfcheck's) gets everything.
            link.listeners.append(lambda msg, now: seen_all.add(msg.get_type()))
            skipped = link.skipped
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:
                link.poll(time.monotonic())
                time.sleep(0.01)
            assert link.skipped == skipped and {"RC_CHANNELS", "HIGHRES_IMU"} <= seen_all
        finally:
            link.close()


def test_attitude_read_from_its_frame_is_the_decoded_attitude():
    # ATTITUDE (100 a second) skips pymavlink's decode when no listener wants it: fed the same
    # frames, that link must hold what a link decoding everything holds: a payload MAVLink 2 cut
    # short (zero rates), a duplicate stamp, one from the past, a NaN, another system's.
    from pymavlink import mavutil

    attitudes = [(1000, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03), (1010, 0.11, -0.21, 0.31, 0.0, 0.0, 0.0),
                 (1010, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0), (1005, 0.6, 0.6, 0.6, 0.0, 0.0, 0.0),
                 (1020, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0), (1030, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                 (1040, -0.12, 0.22, -3.1, 0.0, 0.0, 1.5)]
    links, senders = [], []
    try:
        for everything in (False, True):
            port = free_udp_port()
            link = Link(f"udpin:127.0.0.1:{port}")
            if everything:
                link.listeners.append(lambda msg, now: None)  # selfcheck's kind: every message decoded
            links.append(link)
            senders.append(mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                                      source_component=1))
        stranger = [M.MAVLink(None, srcSystem=7, srcComponent=1) for _ in links]
        for k, (link, tx) in enumerate(zip(links, senders)):
            tx.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, 0, M.MAV_STATE_STANDBY)
            t0 = time.monotonic()
            while link.target_system is None and time.monotonic() - t0 < 5.0:
                link.poll(time.monotonic())
                time.sleep(0.005)
            assert link.target_system == 1
        history = []
        for a in attitudes:
            for link, tx, other in zip(links, senders, stranger):
                tx.mav.attitude_send(*a)
                tx.write(M.MAVLink_attitude_message(a[0] + 500, 1.0, 1.0, 1.0, 0, 0, 0).pack(other))
                time.sleep(0.002)
                link.poll(time.monotonic())
            history.append([(tel.boot_ms, tel.roll_rad, tel.pitch_rad, tel.yaw_rad)
                            for tel in (lk.tel for lk in links)])
        fast, decoded_all = links
        assert fast._fast_attitude and not decoded_all._fast_attitude
        assert all(h[0] == h[1] for h in history), history
        assert [x[1:] for x in fast.attitude_history] == [x[1:] for x in decoded_all.attitude_history]
        assert fast.tel.boot_ms == 1040 and abs(fast.tel.yaw_rad - -3.1) < 1e-6  # float32 on the wire
        assert len(fast.attitude_history) == 4  # 1000, 1010, 1030, 1040: not the duplicate, the past, the NaN
    finally:
        for c in links + senders:
            c.close()
