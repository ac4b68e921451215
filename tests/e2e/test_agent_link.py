"""The agent's MAVLink link over real loopback sockets: per-datagram parsing, verify-then-advance signing, TCP."""

import asyncio
import socket

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_common.link import MavLink, mavlink_timestamp_now

KEY = bytes(range(32))


def _vehicle(key: bytes | None = None, timestamp: int | None = None, system: int = 1) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = mavlink_timestamp_now() if timestamp is None else timestamp
    return mav


def _heartbeat(mav: mavlink.MAVLink, custom_mode: int = 4) -> bytes:
    return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, custom_mode,
                                mavlink.MAV_STATE_STANDBY).pack(mav)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _exchange(datagrams: list[bytes], key: bytes | None = None, wanted: set | None = None) -> tuple[list, MavLink]:
    """Send ``datagrams`` from a plain socket to a udpin link (decoding only ``wanted`` message ids, if given);
    returns what the link decoded."""
    port = _free_udp_port()
    received = []

    async def run():
        link = MavLink(f"udpin:127.0.0.1:{port}", lambda msg, rx_ns: received.append(msg), signing_key=key)
        link.wanted = wanted
        await link.open()
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for data in datagrams:
                sender.sendto(data, ("127.0.0.1", port))
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.1)
        finally:
            sender.close()
            link.close()
        return link

    return received, asyncio.run(run())


def test_a_truncated_datagram_does_not_swallow_the_next_valid_one():
    mav = _vehicle()
    whole = _heartbeat(mav, custom_mode=4)
    received, link = _exchange([whole[:9], _heartbeat(mav, custom_mode=5), b"\xfd\xff garbage", whole])
    assert [m.custom_mode for m in received] == [5, 4]  # both whole frames, none spliced with the fragments
    assert link.counters["messages"] == 2


def test_of_a_datagram_of_several_frames_only_the_wanted_ones_are_decoded_in_order():
    """A vehicle packs a tick's stream into one datagram (uav-sim, ArduPilot): the link decodes what its owner reads."""
    mav = _vehicle()
    m = mavlink
    wanted = {m.MAVLINK_MSG_ID_HEARTBEAT, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, m.MAVLINK_MSG_ID_NAMED_VALUE_INT, None}
    tick = b"".join([mav.attitude_encode(1, 0, 0, 0, 0, 0, 0).pack(mav),
                     mav.local_position_ned_encode(1000, 1.0, 2.0, -3.0, 0, 0, 0).pack(mav),
                     mav.vfr_hud_encode(0, 0, 0, 0, 0, 0).pack(mav),
                     mav.named_value_int_encode(1000, b"SERVED", 7).pack(mav)])
    others = mav.attitude_encode(2, 0, 0, 0, 0, 0, 0).pack(mav) + mav.vfr_hud_encode(0, 0, 0, 0, 0, 0).pack(mav)
    received, link = _exchange([_heartbeat(mav), tick, others, tick[:-3]], wanted=wanted)
    kinds = [msg.get_type() for msg in received]
    # The cut copy still holds a whole LOCAL_POSITION_NED; its cut SERVED never completes.
    assert kinds == ["HEARTBEAT", "LOCAL_POSITION_NED", "NAMED_VALUE_INT", "LOCAL_POSITION_NED"]
    assert received[1].z == -3.0 and received[2].value == 7
    assert link.counters["skipped"] == 1  # the datagram of others' streams: not decoded at all


def test_a_datagram_of_the_largest_udp_size_is_decoded_whole():
    """The receive buffer is sized to the largest UDP payload (not asyncio's 256 KiB, nor anything that would cut):
    every frame of a 65,507-byte datagram arrives."""
    largest = 65_507  # 65,535 - 8 (UDP header) - 20 (IPv4 header)
    mav = _vehicle()
    frames = [_heartbeat(mav, custom_mode=k % 7) for k in range(largest // 21)]
    big = b"".join(frames)
    big += b"\x00" * (largest - len(big))  # padding to the limit: not a frame, counted as such
    assert len(frames[0]) == 21 and len(big) == largest
    received, link = _exchange([big, _heartbeat(mav, custom_mode=9)])
    assert len(received) == len(frames) + 1 and received[-2].custom_mode == (len(frames) - 1) % 7
    assert received[-1].custom_mode == 9


def test_garbage_never_raises_and_is_counted():
    junk = [b"", b"\x00" * 300, b"\xfd" * 20, bytes(range(256)), b"\xfe\x09" + b"\x00" * 5]
    received, link = _exchange(junk + [_heartbeat(_vehicle())])
    assert len(received) == 1 and link.counters["datagrams"] == len(junk) + 1


def test_a_forged_frame_from_the_far_future_does_not_lock_out_the_genuine_stream():
    forged = _heartbeat(_vehicle(key=b"\x99" * 32, timestamp=2**48 - 10), custom_mode=9)  # wrong key, late stamp
    genuine = _vehicle(key=KEY)
    first, second = _heartbeat(genuine, 4), _heartbeat(genuine, 5)
    unsigned = _heartbeat(_vehicle(), 6)
    received, link = _exchange([forged, first, first, unsigned, second], key=KEY)
    # the forgery and the unsigned frame are refused, the replayed frame too; the genuine stream goes on
    assert [m.custom_mode for m in received] == [4, 5]
    assert link.counters["refused_signature"] >= 2


def test_a_tcp_stream_keeps_a_frame_split_across_segments():
    frames = _heartbeat(_vehicle(), 4) + _heartbeat(_vehicle(), 5)
    received = []

    async def run():
        async def serve(reader, writer):
            for chunk in (frames[:7], frames[7:20], frames[20:]):
                writer.write(chunk)
                await writer.drain()
                await asyncio.sleep(0.02)
            await asyncio.sleep(0.2)
            writer.close()

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        link = MavLink(f"tcp:127.0.0.1:{port}", lambda msg, rx_ns: received.append(msg))
        await link.open()
        await asyncio.sleep(0.3)
        link.close()
        server.close()
        await server.wait_closed()

    asyncio.run(run())
    assert [m.custom_mode for m in received] == [4, 5]


def _system_time(mav: mavlink.MAVLink, boot_ms: int) -> bytes:
    return mav.system_time_encode(1_700_000_000_000_000, boot_ms).pack(mav)


def _what(msg) -> tuple[str, int]:
    """A heartbeat's mode, a SYSTEM_TIME's clock: what tells the vehicle's frames from the forger's."""
    return msg.get_type(), msg.custom_mode if msg.get_type() == "HEARTBEAT" else msg.time_boot_ms


def _udp(bind_port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", bind_port))
    s.settimeout(2.0)
    return s


async def _settle(s: float = 0.05) -> None:
    await asyncio.sleep(s)


def test_udpout_hears_only_its_vehicle_a_forger_on_another_local_socket_reaches_nothing():
    received = []
    vehicle, forger = _udp(), _udp()

    async def run():
        link = MavLink(f"udpout:127.0.0.1:{vehicle.getsockname()[1]}", lambda msg, rx_ns: received.append(msg))
        await link.open()
        local = link._transport.get_extra_info("sockname")
        try:
            link.send(link.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                                0, 0, 0))
            data, agent = vehicle.recvfrom(1024)  # the vehicle learns where we speak from, as uav-sim does
            assert data[0] == 0xFD
            mav, fake = _vehicle(), _vehicle()
            vehicle.sendto(_heartbeat(mav, 4), agent)
            vehicle.sendto(_system_time(mav, 100_000), agent)
            await _settle()
            for _ in range(5):  # the same system and component: only the source address tells them apart
                forger.sendto(_heartbeat(fake, 9), agent)
                forger.sendto(_system_time(fake, 5), agent)
            await _settle()
            vehicle.sendto(_system_time(mav, 100_020), agent)
            await _settle(0.1)
            # sends still go to the vehicle on the connected socket
            link.send(link.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                                0, 0, 0))
            assert vehicle.recvfrom(1024)[1] == agent
        finally:
            link.close()
        return link, local

    try:
        link, local = asyncio.run(run())
    finally:
        vehicle.close()
        forger.close()
    assert [_what(m) for m in received] == [("HEARTBEAT", 4), ("SYSTEM_TIME", 100_000), ("SYSTEM_TIME", 100_020)]
    assert link.counters["datagrams"] == 3  # the kernel dropped the forger's ten: they never arrived
    assert local[0] == "127.0.0.1"  # a loopback peer: bound to loopback only


def test_udpout_to_a_vehicle_not_up_yet_counts_the_refusals_and_works_once_it_is():
    port = _free_udp_port()
    received = []

    async def run():
        link = MavLink(f"udpout:127.0.0.1:{port}", lambda msg, rx_ns: received.append(msg))
        await link.open()
        hb = link.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        try:
            for _ in range(3):  # ICMP port unreachable: ConnectionRefusedError on the connected socket
                link.send(hb)
                await _settle()
            assert link.counters["unreachable"] >= 1 and link.is_open
            vehicle = _udp(port)  # the vehicle comes up; our next heartbeat reaches it
            try:
                link.send(hb)
                _, agent = vehicle.recvfrom(1024)
                vehicle.sendto(_heartbeat(_vehicle(), 4), agent)
                await _settle(0.1)
            finally:
                vehicle.close()
        finally:
            link.close()
        return link

    link = asyncio.run(run())
    assert [m.custom_mode for m in received] == [4]
    assert link.counters["socket_errors"] == 0


def test_udpin_locks_onto_the_first_autopilot_heard_drops_other_sources_and_a_reopen_releases_it():
    port = _free_udp_port()
    received = []
    a, b, gcs = _udp(), _udp(), _udp()
    to_link = ("127.0.0.1", port)

    async def run():
        link = MavLink(f"udpin:127.0.0.1:{port}", lambda msg, rx_ns: received.append((msg, rx_ns)))
        await link.open()
        hb = link.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        try:
            # A ground station's heartbeat (not an autopilot) is delivered but takes no lock.
            g = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
            gcs.sendto(g.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(g),
                       to_link)
            await _settle()
            first, second = _vehicle(), _vehicle()
            a.sendto(_heartbeat(first, 4), to_link)
            await _settle()
            b.sendto(_heartbeat(second, 9), to_link)  # same system id: only the address tells them apart
            b.sendto(_system_time(second, 5), to_link)
            a.sendto(_system_time(first, 100_000), to_link)
            await _settle()
            seen = [(m.get_srcComponent(), *_what(m)) for m, _ in received]
            assert seen == [(190, "HEARTBEAT", 0), (1, "HEARTBEAT", 4), (1, "SYSTEM_TIME", 100_000)]
            assert link.counters["foreign_source"] == 2 and link.source == a.getsockname()
            link.send(hb)
            assert a.recvfrom(1024)[0][0] == 0xFD  # replies go to the locked source
            gcs.sendto(b"\xfd anything", to_link)  # dropped before parsing: not even counted malformed
            await _settle()
            assert link.counters["foreign_source"] == 3 and link.counters["malformed"] == 0
            # Closed and opened again (the agent does so after 3 s of silence): a new source is heard.
            link.close()
            await link.open()
            assert link.source is None
            received.clear()
            b.sendto(_heartbeat(second, 9), to_link)
            await _settle()
            assert link.source == b.getsockname() and [m.custom_mode for m, _ in received] == [9]
            a.sendto(_heartbeat(first, 4), to_link)
            await _settle()
            assert len(received) == 1 and link.counters["foreign_source"] == 4  # counters run for the link's life
            # release_source (the payload world's, on a silent vehicle) without reopening: the same
            link.release_source()
            a.sendto(_heartbeat(first, 5), to_link)
            await _settle()
            assert link.source == a.getsockname() and received[-1][0].custom_mode == 5
        finally:
            link.close()
        return link

    try:
        link = asyncio.run(run())
    finally:
        for s in (a, b, gcs):
            s.close()
    assert link.counters["source_locks"] == 3 and link.counters["source_released"] == 1
