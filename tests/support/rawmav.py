"""A bare MAVLink socket for the built-in vehicles' tests: exactly the bytes a test crafts, signed or not."""

from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

KEY = bytes(range(32))  # the signing key the tests' key files hold


class RawClient:
    """A bare UDP socket with pymavlink's codec: sends exactly the bytes a test crafts, parses what comes back."""

    def __init__(self, port: int, source_system: int = 240):
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=0)
        self.reader = mavlink.MAVLink(None)
        self.reader.robust_parsing = True

    def sign(self, key: bytes, link_id: int = 0, timestamp: int | None = None) -> None:
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = link_id
        self.mav.signing.timestamp = timestamp if timestamp is not None else int((time.time() - 1420070400) * 1e5)

    def pack(self, msg) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def receive(self, kind: str, timeout: float, cond=lambda m: True):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            self.reader.buf, self.reader.buf_index = bytearray(), 0  # a frame never spans datagrams
            for msg in self.reader.parse_buffer(data) or []:
                if msg.get_type() == kind and cond(msg):
                    return msg
        return None

    def ack(self, cmd: int, timeout: float = 2.0):
        return self.receive("COMMAND_ACK", timeout, lambda m: m.command == cmd)

    def close(self) -> None:
        self.sock.close()


def probe(client: RawClient, target_system: int = 1):
    """COMMAND_LONG 31999 (unknown: answered UNSUPPORTED) and its acknowledgement, or None."""
    client.send(client.pack(client.mav.command_long_encode(target_system, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)))
    return client.ack(31999)
