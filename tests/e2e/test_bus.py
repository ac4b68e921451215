"""The agents' neighbour bus: message format, the neighbour table, UDP multicast on loopback, MQTT via mosquitto."""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import json
import logging
import socket
import struct

import numpy as np
import pytest

from tests.support.broker import mosquitto  # noqa: F401  (fixture)
from uav_ctrl.bus import (
    BUS_VERSION,
    MAX_MESSAGE_BYTES,
    BusMessageError,
    MqttBus,
    NeighbourMessage,
    NeighbourTable,
    UdpMulticastBus,
    WorldLimits,
    decode,
    encode,
    new_boot,
    open_bus,
    read_bus_key,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
GROUP = "239.255.76.68"
BOOT_A, BOOT_B = "0123456789abcdef", "fedcba9876543210"


SENT_S = 1_800_000_000.0  # a fixed Unix time for messages built at collection (xdist workers must agree)
DROP = object()


def msg(sysid=2, seq=0, boot=BOOT_A, pos_m=(0.0, 0.0, 100.0), served=3, t_s=1.5, step=4, fleet="default",
        sent_s=None) -> NeighbourMessage:
    """A message; ``sent_s`` None: now, as a publishing agent makes it."""
    extra = {} if sent_s is None else {"sent_s": sent_s}
    return NeighbourMessage(sysid=sysid, seq=seq, boot=boot, t_s=t_s, pos_m=pos_m, served=served, step=step,
                            fleet=fleet, **extra)


class Clock:
    """Injected table clock: tests set the time of receipt."""

    def __init__(self, now_s: float = 100.0):
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s


def run(coro, timeout_s: float = 15.0):
    async def bounded():
        async with asyncio.timeout(timeout_s):
            return await coro
    return asyncio.run(bounded())


async def until(cond, what: str, timeout_s: float = 5.0, step=None):
    """Wait until ``cond()`` holds, calling ``step()`` (e.g. a publish) every 20 ms; fail naming ``what``."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not cond():
        if loop.time() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        if step is not None:
            await step()
        await asyncio.sleep(0.02)


@contextlib.asynccontextmanager
async def all_open(buses):
    """Open several buses, close them all at the end."""
    async with contextlib.AsyncExitStack() as stack:
        for bus in buses:
            await stack.enter_async_context(bus)
        yield buses


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --- message -------------------------------------------------------------------------------------------------------

def test_message_round_trips_unsigned_and_signed():
    m = msg(sysid=7, seq=41, pos_m=(1.25, -3.5, 60), served=12, t_s=99.125)
    assert decode(encode(m)) == m
    assert decode(encode(m, KEY), KEY) == m
    assert decode(encode(m, KEY)) == m  # a keyless receiver ignores the signature it cannot check
    assert json.loads(encode(m))["v"] == BUS_VERSION
    assert len(new_boot()) == 16 and new_boot() != new_boot()


def _json_dumps_encoding(m: NeighbourMessage, key: bytes | None = None) -> bytes:
    """The v2 wire format as json.dumps writes it (what encode wrote before it formatted the JSON itself)."""
    body = json.dumps({"v": BUS_VERSION, "fleet": m.fleet, "sysid": m.sysid, "seq": m.seq, "boot": m.boot,
                       "sent_s": m.sent_s, "t_s": m.t_s, "step": m.step, "pos_m": list(m.pos_m), "served": m.served},
                      separators=(",", ":"), allow_nan=False).encode()
    return body if key is None else body + b"#" + hmac.new(key, body, hashlib.sha256).hexdigest().encode()


@pytest.mark.parametrize("key", [None, KEY])
def test_encode_writes_the_bytes_json_dumps_writes(key):
    rng = np.random.default_rng(5)
    floats = [0.0, -0.0, 1.0, 1e-7, 123456789.123, 1e16, 2.5e-300, 4294967.295, 1e300, -1e300]
    for i in range(400):
        pos = tuple(float(x) for x in rng.choice(floats, 3) * rng.choice([1.0, rng.uniform(-2, 2)]))
        m = NeighbourMessage(sysid=np.int64(1 + i % 255), seq=int(rng.integers(0, 2**63 - 1)), boot=new_boot(),
                             t_s=float(rng.choice([0.0, 1.5, 4294967.295, rng.uniform(0, 4e6)])), pos_m=pos,
                             served=int(rng.integers(0, 2**31 - 1)), step=None if i % 3 == 0 else i * 97,
                             fleet=["default", "f1", "A-b_c.9", "x" * 32][i % 4], sent_s=rng.uniform(-1e10, 1e10))
        assert encode(m, key) == _json_dumps_encoding(m, key)


@pytest.mark.parametrize(("field", "value"), [
    ("sysid", 0), ("sysid", 256), ("sysid", True), ("sysid", 2.0), ("seq", -1), ("boot", "0123456789ABCDEF"),
    ("boot", "0123"), ("t_s", float("nan")), ("t_s", -1.0), ("t_s", 1e308), ("t_s", -1e308), ("t_s", 10**310),
    ("pos_m", (1.0, 2.0)), ("pos_m", (0.0, float("inf"), 1.0)), ("served", -1), ("served", "3"),
    ("step", -1), ("step", 2**31), ("step", 1.5), ("fleet", ""), ("fleet", "a/b"), ("fleet", "x" * 33),
    ("fleet", 7), ("sent_s", float("nan")), ("sent_s", "1"),
])
def test_message_refuses_bad_fields_naming_them(field, value):
    fields = {"sysid": 2, "seq": 0, "boot": BOOT_A, "t_s": 0.0, "pos_m": (0.0, 0.0, 0.0), "served": 0, "step": None,
              "fleet": "f1", "sent_s": SENT_S}
    with pytest.raises(ValueError, match=field):
        NeighbourMessage(**{**fields, field: value})


def _json(**changes) -> bytes:
    obj = json.loads(encode(msg(sent_s=SENT_S)))
    obj.update(changes)
    return json.dumps({k: v for k, v in obj.items() if v is not DROP}).encode()


@pytest.mark.parametrize(("data", "reason"), [
    (b"x" * (MAX_MESSAGE_BYTES + 1), "oversized"),
    (b"not json", "malformed"),
    (b"\xff\xfe{}", "malformed"),
    (b"[1, 2]", "malformed"),
    (_json(v=DROP), "malformed"),
    (_json(served=DROP), "malformed"),
    (_json(step=DROP), "malformed"),
    (_json(t_s=1e308), "malformed"),
    (_json(t_s=10**310), "malformed"),  # float() of it overflows: still malformed, not an internal error
    (_json(extra=1), "malformed"),
    (_json(seq=1.5), "malformed"),
    (_json(pos_m=[1, 2]), "malformed"),
    (_json(boot="nothex!!nothex!!"), "malformed"),
    (_json(boot=["0123456789abcdef"]), "malformed"),
    (_json(fleet=["default"]), "malformed"),
    (_json(fleet={"a": 1}), "malformed"),
    (b" " + _json() + b"\n", None),  # whitespace around the object: JSON, as json.loads takes it
    (_json() + b"{}", "malformed"),
    (_json(v=1), "version"),
    (_json(v="2"), "version"),
])
def test_decode_refuses_bad_datagrams_with_the_reason(data, reason):
    if reason is None:
        assert decode(data) == msg(sent_s=SENT_S)
        return
    with pytest.raises(BusMessageError) as err:
        decode(data)
    assert err.value.reason == reason


def test_decode_with_a_key_refuses_unsigned_forged_and_tampered():
    signed = encode(msg(), KEY)
    for data, reason in [(encode(msg()), "unsigned"), (encode(msg(), OTHER_KEY), "forged"),
                         (signed.replace(b'"served":3', b'"served":9'), "forged")]:
        with pytest.raises(BusMessageError) as err:
            decode(data, KEY)
        assert err.value.reason == reason


# --- table ---------------------------------------------------------------------------------------------------------

def test_table_returns_fresh_neighbours_within_3d_range_only():
    clock = Clock()
    table = NeighbourTable(own_sysid=1, stale_s=2.0, clock=clock)
    table.offer(encode(msg(sysid=2, pos_m=(0, 0, 100))))
    table.offer(encode(msg(sysid=3, pos_m=(400, 300, 100))))  # exactly 500 m away: in range
    table.offer(encode(msg(sysid=4, pos_m=(600, 0, 100))))  # 600 m
    table.offer(encode(msg(sysid=5, pos_m=(0, 0, 601))))  # 501 m straight up: 3-D distance counts
    assert [n.sysid for n in table.neighbours((0, 0, 100), range_m=500.0)] == [2, 3]
    assert [n.sysid for n in table.all_fresh()] == [2, 3, 4, 5]
    near = table.neighbours((0, 0, 100), 500.0)[0]
    assert (near.pos_m, near.served, near.t_s, near.received_s) == ((0.0, 0.0, 100.0), 3, 1.5, 100.0)

    clock.now_s += 1.5
    table.offer(encode(msg(sysid=3, seq=1, pos_m=(400, 300, 100))))  # heard again: stays fresh
    clock.now_s += 1.0  # the others were last heard 2.5 s ago
    assert [n.sysid for n in table.neighbours((0, 0, 100), 500.0)] == [3]
    assert table.counters["stale_dropped"] == 3
    with pytest.raises(ValueError, match="range_m"):
        table.neighbours((0, 0, 100), float("nan"))
    with pytest.raises(ValueError, match="own_pos_m"):
        table.neighbours((0, 0), 500.0)


def test_table_drops_replays_and_old_seqs_and_accepts_a_restarted_sender():
    clock, wall = Clock(), Clock(SENT_S)
    table = NeighbourTable(own_sysid=1, clock=clock, wall_clock=wall)
    offer = lambda m: table.offer(encode(m))
    sent = lambda: wall.now_s
    assert offer(msg(seq=0, sent_s=sent())) and offer(msg(seq=1, sent_s=sent()))
    assert offer(msg(seq=5, sent_s=sent()))  # gaps are fine (lost datagrams)
    assert offer(msg(seq=5, sent_s=sent())) is None  # repeated
    assert offer(msg(seq=3, sent_s=sent())) is None  # older
    wall.now_s += 1.0
    assert offer(msg(seq=0, boot=BOOT_B, pos_m=(9, 9, 9), sent_s=sent())) is not None  # restarted: a new boot
    assert table.all_fresh()[0].pos_m == (9.0, 9.0, 9.0)
    assert offer(msg(seq=6, sent_s=sent())) is None  # the old boot was superseded: a replay
    assert offer(msg(sysid=1, seq=0, sent_s=sent())) is None  # our own
    clock.now_s += 10  # the entry goes stale, its history stays
    wall.now_s += 1.0
    assert table.all_fresh() == []
    assert offer(msg(seq=0, boot=BOOT_B, sent_s=sent())) is None
    assert offer(msg(seq=1, boot=BOOT_B, sent_s=sent())) is not None
    c = table.counters
    assert (c["accepted"], c["replayed"], c["out_of_order"], c["own"], c["stale_dropped"]) == (5, 3, 1, 1, 1)


def test_a_replayed_boot_the_receiver_never_saw_cannot_displace_the_live_sender():
    """Item 2 of issue 15: four datagrams of an earlier run silenced every agent for the rest of the run."""
    clock, wall = Clock(), Clock(SENT_S)
    table = NeighbourTable(own_sysid=1, key=KEY, clock=clock, wall_clock=wall)
    offer = lambda m: table.offer(encode(m, KEY))
    earlier_run = [msg(seq=k, boot=BOOT_B, sent_s=SENT_S - 600 + k) for k in range(4)]  # captured 10 min ago
    recent = msg(seq=90, boot=BOOT_B, sent_s=SENT_S - 2.0)  # an agent of this sysid that stopped 2 s ago
    for k in range(50):
        wall.now_s += 0.1
        assert offer(msg(seq=k, boot=BOOT_A, sent_s=wall.now_s)) is not None, f"live message {k} refused"
        if k < 4:
            assert offer(earlier_run[k]) is None
        if k == 10:
            assert offer(recent) is None  # within the freshness window, but older than the live boot's messages
    c = table.counters
    assert (c["accepted"], c["expired"], c["replayed"]) == (50, 4, 1)
    assert table.all_fresh()[0].boot == BOOT_A
    wall.now_s += 0.5
    assert offer(msg(seq=0, boot=BOOT_B, sent_s=wall.now_s)) is not None  # a restart now: it takes over


def test_messages_outside_the_freshness_window_are_expired_either_way():
    wall = Clock(SENT_S)
    table = NeighbourTable(own_sysid=1, wall_clock=wall, max_age_s=5.0)
    assert table.offer(encode(msg(sysid=2, sent_s=SENT_S - 5.5))) is None
    assert table.offer(encode(msg(sysid=3, sent_s=SENT_S + 5.5))) is None  # from the future: a forged clock
    assert table.offer(encode(msg(sysid=4, sent_s=SENT_S - 4.5))) is not None
    assert table.counters["expired"] == 2


def test_another_fleets_messages_are_dropped_and_counted_not_taken_for_forgeries():
    table = NeighbourTable(own_sysid=1, key=KEY, fleet="run-a")
    assert table.offer(encode(msg(sysid=2, fleet="run-b"), OTHER_KEY)) is None
    assert table.offer(encode(msg(sysid=3, fleet="run-b"))) is None
    assert table.offer(encode(msg(sysid=4, fleet="run-a"), KEY)) is not None
    c = table.counters
    assert (c["other_fleet"], c["forged"], c["unsigned"], c["accepted"]) == (2, 0, 0, 1)


@pytest.mark.parametrize(("changes", "why"), [
    ({"pos_m": (1e300, 0.0, 100.0)}, "outside the area"),
    ({"pos_m": (-600.0, 0.0, 100.0)}, "outside the area"),
    ({"pos_m": (500.0, 500.0, 1000.0)}, "outside the area"),
    ({"served": 2**31 - 1}, "serves 2147483647 users"),
    ({"served": 401}, "serves 401 users"),
    ({"step": 2**31 - 1}, "world step"),
])
def test_implausible_neighbours_are_refused_naming_the_field(changes, why, caplog):
    limits = WorldLimits(size_x_m=1000.0, size_y_m=1000.0, max_altitude_m=400.0, max_served=400)
    table = NeighbourTable(own_sysid=1, limits=limits)
    table.own_step = 40
    assert table.offer(encode(msg(sysid=2, pos_m=(1400.0, -450.0, 0.0), served=400, step=120))) is not None
    with caplog.at_level(logging.WARNING, logger="uav_ctrl.bus.table"):
        assert table.offer(encode(msg(sysid=3, **changes))) is None
    assert table.counters["implausible"] == 1 and why in caplog.text


@pytest.mark.parametrize(("data", "reason"), [
    (b"", "malformed"), (b"\x00" * 600, "oversized"), (None, "malformed"), ("a str", "malformed"),
    (b'{"v":2}', "malformed"), (b'{"v":1}', "version"), (_json(v=7), "version"),
])
def test_table_offer_counts_bad_input_and_never_raises(data, reason):
    table = NeighbourTable(own_sysid=1)
    assert table.offer(data) is None
    assert table.counters[reason] == 1 and table.counters["accepted"] == 0


def test_table_with_key_accepts_signed_only():
    table = NeighbourTable(own_sysid=1, key=KEY)
    assert table.offer(encode(msg(sysid=2))) is None
    assert table.offer(encode(msg(sysid=3), OTHER_KEY)) is None
    assert table.offer(encode(msg(sysid=4), KEY)) is not None
    assert (table.counters["unsigned"], table.counters["forged"], table.counters["accepted"]) == (1, 1, 1)
    with pytest.raises(ValueError, match="at least 16"):
        NeighbourTable(own_sysid=1, key=b"short")


def test_table_full_refuses_new_sysids_until_entries_go_stale():
    clock = Clock()
    table = NeighbourTable(own_sysid=1, clock=clock, max_neighbours=2)
    assert table.offer(encode(msg(sysid=2))) and table.offer(encode(msg(sysid=3)))
    assert table.offer(encode(msg(sysid=4))) is None and table.counters["table_full"] == 1
    assert table.offer(encode(msg(sysid=2, seq=1))) is not None  # known sysids still update
    clock.now_s += 3
    assert table.offer(encode(msg(sysid=4))) is not None


def test_table_warns_when_another_agent_uses_our_sysid(caplog):
    table = NeighbourTable(own_sysid=1)
    table.own_boot = BOOT_A
    with caplog.at_level(logging.WARNING, logger="uav_ctrl.bus.table"):
        table.offer(encode(msg(sysid=1, boot=BOOT_A)))
        assert not caplog.records
        table.offer(encode(msg(sysid=1, boot=BOOT_B)))
    assert "our sysid 1" in caplog.text and table.counters["own"] == 2


# --- key file and URLs ---------------------------------------------------------------------------------------------

def test_read_bus_key_takes_hex_or_raw_and_refuses_short_keys(tmp_path):
    (tmp_path / "hex.key").write_text(KEY.hex() + "\n")
    (tmp_path / "raw.key").write_bytes(b"\x00\xff" * 16)
    (tmp_path / "short.key").write_text("00112233")
    (tmp_path / "odd.key").write_text("0" * 33)
    assert read_bus_key(tmp_path / "hex.key") == KEY
    assert read_bus_key(tmp_path / "raw.key") == b"\x00\xff" * 16
    with pytest.raises(ValueError, match="4-byte key; at least 16"):
        read_bus_key(tmp_path / "short.key")
    with pytest.raises(ValueError, match="odd number"):
        read_bus_key(tmp_path / "odd.key")
    with pytest.raises(ValueError, match="cannot read"):
        read_bus_key(tmp_path / "missing.key")


def test_open_bus_parses_urls():
    udp = open_bus("udp", own_sysid=3)
    assert isinstance(udp, UdpMulticastBus) and (udp.group, udp.port, udp.iface) == (GROUP, 14499, "127.0.0.1")
    udp = open_bus("udp://239.1.2.3:5000?iface=127.0.0.1", own_sysid=3, stale_s=4.0)
    assert (udp.group, udp.port, udp.table.stale_s) == ("239.1.2.3", 5000, 4.0)
    mq = open_bus("mqtt://agent:p%40ss@broker.local:1884?topic=fleet/a", own_sysid=3, fleet="run-7")
    assert isinstance(mq, MqttBus) and (mq.host, mq.port, mq._password) == ("broker.local", 1884, "p@ss")
    assert (mq.topic, mq.subscription) == ("fleet/a/run-7/3", "fleet/a/run-7/+")  # a fleet hears only its own
    mq = open_bus("mqtt://127.0.0.1", own_sysid=4, username="u", password="p")
    assert (mq.port, mq.topic, mq._username) == (1883, "mad-ddqn/neighbours/default/4", "u")


@pytest.mark.parametrize(("url", "complaint"), [
    ("tcp://host", "allowed"), ("udp:239.1.1.1", "allowed"), ("udp://10.0.0.1:5000", "224.0.0.0/4"),
    ("udp://239.1.1.1:99999", "1..65535"), ("udp://239.1.1.1?ttl=3", "among ['iface']"),
    ("udp://239.1.1.1?iface=lo", "iface"), ("mqtt://", "no MQTT broker host"), ("mqtt://h/path", "path"),
    ("mqtt://h?topic=a/+", "topic prefix"), ("mqtt://h?qos=1", "among ['topic']"),
])
def test_open_bus_refuses_bad_urls_saying_what_is_allowed(url, complaint):
    with pytest.raises(ValueError, match=complaint.replace("[", r"\[").replace("]", r"\]")):
        open_bus(url, own_sysid=1)


# --- UDP multicast on loopback -------------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [2, 3])
def test_udp_buses_hear_each_other_not_themselves(n):
    port = free_udp_port()

    async def main():
        buses = [open_bus(f"udp://{GROUP}:{port}", own_sysid=sysid) for sysid in range(1, n + 1)]
        boots = [new_boot() for _ in buses]
        seq = 0

        async def step():
            nonlocal seq
            for i, bus in enumerate(buses):
                await bus.publish(msg(sysid=i + 1, seq=seq, boot=boots[i], pos_m=(10.0 * i, 0, 50), served=i))
            seq += 1

        async with all_open(buses):
            heard = lambda: all(len(b.table.all_fresh()) == n - 1 for b in buses)
            await until(heard, "every bus to hear all others", step=step)
            for i, bus in enumerate(buses):
                fresh = bus.table.all_fresh()
                assert sorted(nb.sysid for nb in fresh) == [s for s in range(1, n + 1) if s != i + 1]
                assert bus.table.counters["own"] >= 1  # multicast loops back to the sender, which drops it
                assert bus.counters["sent"] == seq and bus.counters["send_errors"] == 0
                assert {nb.sysid: nb.served for nb in fresh} == {s: s - 1 for s in range(1, n + 1) if s != i + 1}

    run(main())


def _stranger_socket(port: int) -> socket.socket:
    """A plain socket that sends to the group on loopback and listens to it (to capture datagrams to replay)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    s.bind((GROUP, port))
    s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                 struct.pack("4s4s", socket.inet_aton(GROUP), socket.inet_aton("127.0.0.1")))
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
    s.setblocking(False)
    return s


def test_udp_with_key_drops_strangers_forgeries_and_replays():
    port = free_udp_port()
    url = f"udp://{GROUP}:{port}?iface=127.0.0.1"

    async def main():
        loop = asyncio.get_running_loop()
        a, b = open_bus(url, own_sysid=1, key=KEY), open_bus(url, own_sysid=2, key=KEY)
        wrong = open_bus(url, own_sysid=9, key=OTHER_KEY)
        stranger = _stranger_socket(port)
        try:
            async with all_open([a, b, wrong]):
                await b.publish(msg(sysid=2, seq=0, boot=BOOT_B))
                captured = await asyncio.wait_for(loop.sock_recv(stranger, 2048), 5)  # b's signed datagram
                await until(lambda: a.table.counters["accepted"] == 1, "a to accept b's signed message")
                await wrong.publish(msg(sysid=9, seq=0))
                for data in [encode(msg(sysid=7)), b"\x00garbage", b"{" * (MAX_MESSAGE_BYTES + 10),
                             encode(msg(sysid=7, seq=1), OTHER_KEY), captured]:
                    stranger.sendto(data, (GROUP, port))
                # garbage counts as unsigned: with a key, nothing but the fleet is read before the signature checks
                expected = {"forged": 2, "unsigned": 2, "malformed": 0, "oversized": 1, "replayed": 1}
                got = lambda: {k: a.table.counters[k] for k in expected}
                await until(lambda: got() == expected, f"a to count the strangers' datagrams {expected}")
                await b.publish(msg(sysid=2, seq=1, boot=BOOT_B))  # the bus keeps working
                await until(lambda: a.table.counters["accepted"] == 2, "a to accept b's next message")
                assert [(n.sysid, n.seq) for n in a.table.all_fresh()] == [(2, 1)]
                await until(lambda: wrong.table.counters["forged"] >= 3, "the wrong-key bus to refuse b's messages")
                assert wrong.table.counters["accepted"] == 1  # the stranger's datagram signed with its key
        finally:
            stranger.close()

    run(main())


def test_udp_restarted_sender_is_accepted_with_seq_from_zero():
    port = free_udp_port()
    url = f"udp://{GROUP}:{port}"

    async def main():
        async def agent_run(a, boot: str, steps: int):
            async with open_bus(url, own_sysid=2) as b:
                for seq in range(steps):
                    await b.publish(msg(sysid=2, seq=seq, boot=boot))
                await until(lambda: [(n.boot, n.seq) for n in a.table.all_fresh()] == [(boot, steps - 1)],
                            f"a to hear boot {boot} up to seq {steps - 1}")

        async with open_bus(url, own_sysid=1) as a:
            await agent_run(a, BOOT_A, 5)
            await agent_run(a, BOOT_B, 2)  # the same agent, started again: seq from 0 under a new boot
            assert a.table.counters["accepted"] == 7
            assert a.table.counters["replayed"] == 0 and a.table.counters["out_of_order"] == 0

    run(main())


def test_udp_bus_refuses_misuse_clearly():
    async def main():
        bus = open_bus(f"udp://{GROUP}:{free_udp_port()}", own_sysid=1)
        with pytest.raises(RuntimeError, match="not open"):
            bus.publish_nowait(msg(sysid=1))
        async with bus:
            with pytest.raises(ValueError, match="sysid 2"):
                await bus.publish(msg(sysid=2))

    run(main())


# --- MQTT through a real mosquitto ---------------------------------------------------------------------------------

def _mqtt_url(broker, password="secret") -> str:
    return f"mqtt://agent:{password}@127.0.0.1:{broker.port}"


async def _exchange(a, b, boots, start_seq: int, what: str) -> int:
    """Publish from both until each has heard the other's message of seq >= start_seq; returns the next seq."""
    seq = start_seq

    async def step():
        nonlocal seq
        a.publish_nowait(msg(sysid=1, seq=seq, boot=boots[0]))
        await b.publish(msg(sysid=2, seq=seq, boot=boots[1]))
        seq += 1

    def heard(bus, other):
        return any(n.sysid == other and n.seq >= start_seq for n in bus.table.all_fresh())

    await until(lambda: heard(a, 2) and heard(b, 1), what, step=step)
    return seq


def test_mqtt_buses_exchange_messages_with_password_and_key(mosquitto):  # noqa: F811
    async def main():
        a, b = (open_bus(_mqtt_url(mosquitto), own_sysid=sysid, key=KEY) for sysid in (1, 2))
        other = [open_bus(_mqtt_url(mosquitto) + "?topic=test/fleet", own_sysid=sysid, key=KEY) for sysid in (3, 4)]
        async with all_open([a, b, *other]):
            for bus in (a, b, *other):
                assert await bus.wait_connected(5)
            await _exchange(a, b, (BOOT_A, BOOT_B), 0, "a and b to hear each other")
            assert a.counters["connects"] == 1 and a.table.counters["own"] >= 1
            assert a.table.counters["forged"] == 0 and a.counters["send_errors"] == 0
            await until(lambda: [n.sysid for n in other[1].table.all_fresh()] == [3], "4 to hear 3 on its prefix",
                        step=lambda: other[0].publish(msg(sysid=3, seq=other[0].counters["sent"])))
            assert [n.sysid for n in a.table.all_fresh()] == [2]  # another topic prefix is another fleet

    run(main())


def test_mqtt_wrong_password_fails_cleanly_and_keeps_retrying(mosquitto, caplog):  # noqa: F811
    async def main():
        async with open_bus(_mqtt_url(mosquitto, password="pw-not-in-logs"), own_sysid=1) as bus:
            await until(lambda: bus.counters["connect_failures"] >= 3, "three failed connection attempts")
            assert not bus.connected and bus.counters["connects"] == 0
            await bus.publish(msg(sysid=1, seq=0))
            bus.publish_nowait(msg(sysid=1, seq=1))
            assert bus.counters["publish_dropped"] == 2 and bus.counters["sent"] == 0

    with caplog.at_level(logging.WARNING, logger="uav_ctrl.bus.mqtt"):
        run(main())
    assert "cannot connect to mqtt://127.0.0.1" in caplog.text
    assert "pw-not-in-logs" not in caplog.text  # passwords stay out of the log


def test_mqtt_buses_reconnect_and_resubscribe_after_broker_restart(mosquitto):  # noqa: F811
    async def main():
        async with open_bus(_mqtt_url(mosquitto), own_sysid=1) as a, open_bus(_mqtt_url(mosquitto), own_sysid=2) as b:
            assert await a.wait_connected(5) and await b.wait_connected(5)
            seq = await _exchange(a, b, (BOOT_A, BOOT_B), 0, "a and b to hear each other before the restart")
            await asyncio.to_thread(mosquitto.stop)
            await until(lambda: not a.connected and not b.connected, "both buses to notice the broker is gone")
            dropped = a.counters["publish_dropped"]
            await a.publish(msg(sysid=1, seq=seq, boot=BOOT_A))  # while down: dropped, not raised, not blocked
            assert a.counters["publish_dropped"] == dropped + 1
            await asyncio.to_thread(mosquitto.start)
            assert await a.wait_connected(8) and await b.wait_connected(8)
            assert a.counters["reconnects"] == 1 and b.counters["reconnects"] == 1
            await _exchange(a, b, (BOOT_A, BOOT_B), seq + 1, "messages to flow again after the restart")
            assert a.counters["disconnects"] == 1 and a.table.counters["replayed"] == 0

    run(main(), timeout_s=25)


def test_two_fleets_on_one_group_and_port_never_take_each_others_messages():
    """Item 1 of issue 15: fleets that share a multicast group count each other as other_fleet, refuse nothing of
    their own, and never list a stranger as a neighbour."""
    port = free_udp_port()
    url = f"udp://{GROUP}:{port}"

    async def main():
        fleets = {"run-a": [1, 2], "run-b": [1, 2, 3]}  # the same sysids in both, as two `uav-fleet up` give them
        buses = {(f, s): open_bus(url, own_sysid=s, key=KEY, fleet=f) for f, sysids in fleets.items() for s in sysids}
        boots = {k: new_boot() for k in buses}
        seq = 0

        async def step():
            nonlocal seq
            for (f, s), bus in buses.items():
                await bus.publish(msg(sysid=s, seq=seq, boot=boots[f, s], fleet=f))
            seq += 1

        async with all_open(list(buses.values())):
            heard = lambda: all(len(b.table.all_fresh()) == len(fleets[f]) - 1 for (f, _), b in buses.items())
            await until(heard, "every bus to hear the rest of its fleet", step=step)
            for _ in range(5):
                await step()
            await asyncio.sleep(0.1)
            for (f, s), bus in buses.items():
                c = bus.table.counters
                assert sorted(n.sysid for n in bus.table.all_fresh()) == [x for x in fleets[f] if x != s]
                assert all(n.boot in boots.values() and (f, n.sysid) in boots and boots[f, n.sysid] == n.boot
                           for n in bus.table.all_fresh())
                strangers = sum(len(v) for k, v in fleets.items() if k != f)
                assert c["other_fleet"] >= strangers * 5, f"{f}/{s}: {dict(c)}"
                refused = {k: c[k] for k in ("forged", "unsigned", "replayed", "out_of_order", "expired", "malformed")}
                assert not any(refused.values()), f"{f}/{s} refused genuine messages: {refused}"

    run(main())


def test_two_fleets_on_one_broker_do_not_even_receive_each_other(mosquitto):  # noqa: F811
    async def main():
        a1, a2 = (open_bus(_mqtt_url(mosquitto), own_sysid=s, fleet="run-a") for s in (1, 2))
        b1 = open_bus(_mqtt_url(mosquitto), own_sysid=1, fleet="run-b")
        async with all_open([a1, a2, b1]):
            for bus in (a1, a2, b1):
                assert await bus.wait_connected(5)

            async def step():
                await b1.publish(msg(sysid=1, seq=b1.counters["sent"], boot=BOOT_B, fleet="run-b"))
                await a1.publish(msg(sysid=1, seq=a1.counters["sent"], boot=BOOT_A, fleet="run-a"))

            await until(lambda: [n.sysid for n in a2.table.all_fresh()] == [1], "a2 to hear a1", step=step)
            for _ in range(5):
                await step()
            await asyncio.sleep(0.2)
            assert a2.table.all_fresh()[0].boot == BOOT_A
            assert a2.table.counters["other_fleet"] == 0  # not delivered at all: another topic
            assert b1.table.counters["accepted"] == 0 and b1.table.counters["own"] >= 1

    run(main())
