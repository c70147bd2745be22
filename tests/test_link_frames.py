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


def fast_and_decoding_links(decode_all) -> tuple[list, list]:
    """Two links, each with a PX4 stand-in sending to it (system 1) and heard: the first with no
    listener (the node's fast paths), the second with `decode_all(link)` applied."""
    from pymavlink import mavutil

    links, senders = [], []
    for everything in (False, True):
        port = free_udp_port()
        link = Link(f"udpin:127.0.0.1:{port}")
        if everything:
            decode_all(link)
        links.append(link)
        senders.append(mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1))
    for link, tx in zip(links, senders):
        tx.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, 0, M.MAV_STATE_STANDBY)
        t0 = time.monotonic()
        while link.target_system is None and time.monotonic() - t0 < 5.0:
            link.poll(time.monotonic())
            time.sleep(0.005)
        assert link.target_system == 1
    return links, senders


def test_attitude_read_from_its_frame_is_the_decoded_attitude():
    # ATTITUDE (100 a second) skips pymavlink's decode when no listener wants it: fed the same
    # frames, that link must hold what a link decoding everything holds: a payload MAVLink 2 cut
    # short (zero rates), a duplicate stamp, one from the past, a NaN, another system's.
    attitudes = [(1000, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03), (1010, 0.11, -0.21, 0.31, 0.0, 0.0, 0.0),
                 (1010, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0), (1005, 0.6, 0.6, 0.6, 0.0, 0.0, 0.0),
                 (1020, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0), (1030, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                 (1040, -0.12, 0.22, -3.1, 0.0, 0.0, 1.5)]
    # selfcheck's kind of listener: every message decoded
    links, senders = fast_and_decoding_links(lambda link: link.listeners.append(lambda msg, now: None))
    try:
        stranger = [M.MAVLink(None, srcSystem=7, srcComponent=1) for _ in links]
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


def test_setpoint_and_vision_frames_are_the_bytes_pymavlink_packs():
    # SET_ATTITUDE_TARGET (100 a second) and VISION_POSITION_ESTIMATE are framed by the link
    # itself (frame_v2): each must be byte for byte what pymavlink packs with the same sequence
    # number, the sequence must move as pymavlink's does, and a signed link must still sign.
    import socket

    for key in (None, b"s" * 32):
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(2.0)
        link = Link(f"udpout:127.0.0.1:{rx.getsockname()[1]}", signing_key=key)
        try:
            link.target_system, link.target_component = 1, 1
            link.px4_offset_s = 0.25
            mav = link.conn.mav
            got, want = [], []
            for k in range(3):
                seq = mav.seq
                ref = M.MAVLink(None, srcSystem=mav.srcSystem, srcComponent=mav.srcComponent)
                ref.seq = seq
                q = (0.99, 0.01 * k, -0.02, 0.1)
                link.send_attitude_target(12.345 + k, q, 0.55 - 0.01 * k)
                link.send_vision_position(12.3 + k, (1.0, -2.0 * k, -1.5), (0.01, -0.02, 1.2), (0.01, 0.02, 0.03))
                got += [rx.recv(512), rx.recv(512)]
                assert mav.seq == (seq + 2) % 256
                if key is None:
                    want.append(M.MAVLink_set_attitude_target_message(
                        int((12.345 + k) * 1000), 1, 1, 7, list(q), 0.0, 0.0, 0.0, 0.55 - 0.01 * k).pack(ref))
                    ref.seq = (seq + 1) % 256
                    cov = [0.0] * 21
                    cov[0], cov[6], cov[11], cov[15], cov[18], cov[20] = 0.01 ** 2, 0.02 ** 2, 0.03 ** 2, 0.01, 0.01, 0.05 ** 2
                    want.append(M.MAVLink_vision_position_estimate_message(
                        int((12.3 + k + 0.25) * 1e6), 1.0, -2.0 * k, -1.5, 0.01, -0.02, 1.2, cov, 0).pack(ref))
            if key is None:
                assert got == want
            else:  # pymavlink frames and signs them: 13 signature bytes, the signed flag
                assert all(f[2] & M.MAVLINK_IFLAG_SIGNED and len(f) == 10 + f[1] + 2 + 13 for f in got)
            dec = M.MAVLink(None)
            msgs = [dec.decode(bytearray(f)) for f in got]
            assert [m.get_type() for m in msgs] == ["SET_ATTITUDE_TARGET", "VISION_POSITION_ESTIMATE"] * 3
            assert abs(msgs[4].thrust - 0.53) < 1e-6 and msgs[5].y == -4.0 and msgs[5].usec == 14_550_000
        finally:
            link.close()
            rx.close()


def test_local_position_read_from_its_frame_is_the_decoded_one():
    # LOCAL_POSITION_NED (30 a second) is read from its frame once no listener wants it (a camera
    # flight's pose source stops listening at its first pose): the same telemetry as a decode.
    positions = [(1000, 1.5, -2.25, -1.0, 0.1, 0.0, 0.0), (1010, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # all trimmed
                 (1020, float("nan"), 1.0, 1.0, 0.0, 0.0, 0.0), (1030, 3.0, 4.0, -0.5, 0.0, 0.0, 0.0)]
    links, senders = fast_and_decoding_links(lambda link: link.listen(lambda msg, now: None, ("LOCAL_POSITION_NED",)))
    try:
        other = M.MAVLink(None, srcSystem=7, srcComponent=1)
        history = []
        for p in positions:
            for link, tx in zip(links, senders):
                tx.mav.local_position_ned_send(*p)
                tx.write(M.MAVLink_local_position_ned_message(p[0], 9.0, 9.0, 9.0, 0, 0, 0).pack(other))
                time.sleep(0.002)
                link.poll(time.monotonic())
            history.append([lk.tel.local_pos_ned_m for lk in links])
        fast, decoded_all = links
        assert fast._fast_local and not decoded_all._fast_local
        assert all(h[0] == h[1] for h in history), history
        assert [h[0] for h in history] == [(1.5, -2.25, -1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (3.0, 4.0, -0.5)]
        decoded_all.unlisten(decoded_all.listeners[0])  # and a listener that leaves gives the fast path back
        decoded_all.poll(time.monotonic())
        assert decoded_all._fast_local
    finally:
        for c in links + senders:
            c.close()
