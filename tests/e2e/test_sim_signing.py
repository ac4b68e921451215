"""MAVLink 2 signing on the built-in vehicles: a forged or replayed frame is refused, the key holder never locked
out, over real loopback UDP."""

from pymavlink import mavutil

from tests.support.mavsim import Sim
from tests.support.rawmav import KEY, RawClient, probe

M = mavutil.mavlink


# -- verify the signature first, then advance the stream's timestamp ----------------------------------------
def test_a_wrong_key_frame_with_a_far_future_timestamp_does_not_lock_out_the_key_holder(key_file):
    sim = Sim("--signing-key", str(key_file), n=1)
    genuine, forger = RawClient(sim.ports[1], 251), RawClient(sim.ports[1], 251)
    try:
        genuine.sign(KEY, link_id=3)
        assert probe(genuine) is not None
        forger.sign(bytes(32), link_id=3, timestamp=2**48 - 100)  # the same stream, the wrong key
        for _ in range(100):
            forger.send(forger.pack(forger.mav.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)))
        assert forger.ack(31999, 0.5) is None
        assert probe(genuine) is not None  # the key holder's next command is still accepted
    finally:
        genuine.close()
        forger.close()
        err = sim.close()
    assert int(err.split("refused signature ")[1].split()[0]) >= 100


# -- a replay is refused by every vehicle of the fleet ------------------------------------------------------
def test_a_signed_broadcast_command_captured_on_one_vehicle_is_refused_by_another(key_file):
    sim = Sim("--signing-key", str(key_file), n=2)
    sender, attacker = RawClient(sim.ports[1], 250), RawClient(sim.ports[2], 249)
    try:
        sender.sign(KEY, link_id=1)
        packet = sender.pack(sender.mav.command_long_encode(0, 0, 31999, 0, 0, 0, 0, 0, 0, 0, 0))  # to all systems
        sender.send(packet)
        assert sender.ack(31999) is not None
        attacker.send(packet)  # the captured bytes, to vehicle 2
        assert attacker.ack(31999, 1.0) is None
    finally:
        sender.close()
        attacker.close()
        sim.close()


def test_a_ground_station_with_one_connection_per_vehicle_on_the_same_link_id_is_accepted(key_file):
    sim = Sim("--signing-key", str(key_file), n=2)
    links = [RawClient(sim.ports[i], 255) for i in (1, 2)]
    try:
        for link in links:
            link.sign(KEY, link_id=0)  # QGroundControl-style: the same system, component and link id everywhere
        links[1].mav.signing.timestamp -= 50_000  # the second connection's clock half a second behind
        for _ in range(5):
            for sysid, link in zip((1, 2), links, strict=True):
                assert probe(link, sysid) is not None
    finally:
        for link in links:
            link.close()
        sim.close()


def test_a_raw_key_that_begins_and_ends_with_whitespace_bytes_is_accepted(tmp_path):
    key = b" \t" + bytes(range(100, 128)) + b"\r\n"
    assert len(key) == 32
    (tmp_path / "key").write_bytes(key)
    sim = Sim("--signing-key", str(tmp_path / "key"), n=1)
    client = RawClient(sim.ports[1], 250)
    try:
        client.sign(key)
        assert probe(client) is not None
    finally:
        client.close()
        sim.close()
