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


def _exchange(datagrams: list[bytes], key: bytes | None = None) -> tuple[list, MavLink]:
    """Send ``datagrams`` from a plain socket to a udpin link; returns what the link decoded."""
    port = _free_udp_port()
    received = []

    async def run():
        link = MavLink(f"udpin:127.0.0.1:{port}", lambda msg, rx_ns: received.append(msg), signing_key=key)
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
