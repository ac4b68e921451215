"""The neighbour bus through an MQTT broker (aiomqtt), for fleets whose agents share no multicast link.

Each agent publishes on ``{prefix}/{fleet}/{sysid}`` at QoS 0 and subscribes to ``{prefix}/{fleet}/+``: fleets
that share a broker do not even receive each other's messages. A background task owns the
connection: on loss it reconnects with full-jitter exponential backoff and subscribes again after every connect
(a restarted broker has forgotten the subscriptions). Publishing while disconnected is dropped and counted:
a position of a few seconds ago is of no use to the neighbours.
"""

from __future__ import annotations

import asyncio
import logging
import os
import random
import time
from typing import Any, Self

import aiomqtt
from paho.mqtt.client import MQTT_ERR_NO_CONN

from mavlink_common.ratelimit import LogLimiter

from .base import NeighbourBus
from .message import NeighbourMessage, encode
from .table import NeighbourTable

logger = logging.getLogger(__name__)

DEFAULT_PORT = 1883
DEFAULT_TOPIC_PREFIX = "mad-ddqn/neighbours"
_SEND_QUEUE = 16  # publish_nowait messages waiting for the sender task; more are dropped (newer ones follow)
_INCOMING_QUEUE = 4096  # bounds aiomqtt's queue under a flood; the table reads it as fast as it fills


def check_topic_prefix(prefix: str) -> str:
    if (not isinstance(prefix, str) or not prefix or prefix.startswith("/") or prefix.endswith("/")
            or any(c in prefix for c in "+#\0")):
        raise ValueError(f"MQTT topic prefix must be non-empty, without '+', '#' or a leading/trailing '/', "
                         f"got {prefix!r}")
    return prefix


class Backoff:
    """Full-jitter exponential backoff: the n-th consecutive failure waits uniform(0, min(max_s, initial_s 2^n))."""

    def __init__(self, initial_s: float = 0.1, max_s: float = 5.0, rng: random.Random | None = None):
        if not 0 < initial_s <= max_s:
            raise ValueError(f"backoff needs 0 < initial_s <= max_s, got initial_s={initial_s}, max_s={max_s}")
        self.initial_s, self.max_s = initial_s, max_s
        self.failures = 0
        self._rng = rng or random.Random()

    def next_delay_s(self) -> float:
        cap_s = min(self.max_s, self.initial_s * 2.0 ** min(self.failures, 60))
        self.failures += 1
        return self._rng.uniform(0.0, cap_s)

    def reset(self) -> None:
        self.failures = 0


class MqttBus(NeighbourBus):
    """Counters besides ``sent``/``send_errors``: ``connects``, ``reconnects`` (connects after the first),
    ``connect_failures``, ``disconnects``, ``publish_dropped`` (not connected, or the nowait queue full),
    ``retained_ignored`` (retained messages are someone's old state, never a live neighbour)."""

    def __init__(self, *, own_sysid: int, host: str, port: int = DEFAULT_PORT, key: bytes | None = None,
                 stale_s: float = 2.0, username: str | None = None, password: str | None = None,
                 topic_prefix: str = DEFAULT_TOPIC_PREFIX, backoff_initial_s: float = 0.1,
                 backoff_max_s: float = 5.0, keepalive_s: int = 10, timeout_s: float = 5.0,
                 publish_timeout_s: float = 0.5, **table: Any):
        if not isinstance(host, str) or not host:
            raise ValueError(f"MQTT host must be a non-empty host name or address, got {host!r}")
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise ValueError(f"MQTT port must be an integer in 1..65535, got {port!r}")
        if password is not None and username is None:
            raise ValueError("an MQTT password needs a user name")
        super().__init__(NeighbourTable(own_sysid, key=key, stale_s=stale_s, **table))
        self.host, self.port = host, port
        self.where = f"mqtt://{host}:{port}" + (f" as {username!r}" if username else "")
        fleet_topic = f"{check_topic_prefix(topic_prefix)}/{self.table.fleet}"
        self.topic = f"{fleet_topic}/{own_sysid}"
        self.subscription = f"{fleet_topic}/+"
        self.counters.update(dict.fromkeys(("connects", "reconnects", "connect_failures", "disconnects",
                                            "publish_dropped", "retained_ignored"), 0))
        self._key = key
        self._username, self._password = username, password
        self._identifier = f"uav-agent-{own_sysid}-{os.urandom(4).hex()}"  # unique: two clients never kick each other
        self._backoff = Backoff(backoff_initial_s, backoff_max_s)
        self._keepalive_s, self._timeout_s, self._publish_timeout_s = keepalive_s, timeout_s, publish_timeout_s
        self._client: aiomqtt.Client | None = None
        self._connected = asyncio.Event()
        self._queue: asyncio.Queue[bytes] = asyncio.Queue(_SEND_QUEUE)
        self._tasks: list[asyncio.Task] = []
        self._log = LogLimiter(logger)

    @property
    def connected(self) -> bool:
        return self._client is not None

    async def wait_connected(self, timeout_s: float) -> bool:
        """True once connected and subscribed; False if that did not happen within ``timeout_s``."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._connected.wait()
        except TimeoutError:
            return False
        return True

    async def __aenter__(self) -> Self:
        if self._tasks:
            raise RuntimeError(f"neighbour bus {self.where} is already open")
        sysid = self.table.own_sysid
        self._tasks = [asyncio.create_task(self._connection_loop(), name=f"neighbour-bus-{sysid}-mqtt-connection"),
                       asyncio.create_task(self._sender_loop(), name=f"neighbour-bus-{sysid}-mqtt-sender")]
        return self

    async def __aexit__(self, exc_type, exc, tb) -> None:
        tasks, self._tasks = self._tasks, []
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)  # the client disconnects as its context unwinds
        while not self._queue.empty():
            self._queue.get_nowait()

    async def _connection_loop(self) -> None:
        while True:
            connected_at_s = None
            try:
                async with aiomqtt.Client(self.host, self.port, username=self._username, password=self._password,
                                          identifier=self._identifier, keepalive=self._keepalive_s,
                                          timeout=self._timeout_s,
                                          max_queued_incoming_messages=_INCOMING_QUEUE) as client:
                    await client.subscribe(self.subscription, qos=0)
                    connected_at_s = time.monotonic()
                    self._on_connected(client)
                    async for message in client.messages:
                        self._received(message)
            except aiomqtt.MqttError as exc:
                self._on_lost(connected_at_s, exc)
            except Exception:  # not the network: a bug, logged with its traceback; the bus keeps trying
                logger.exception("neighbour bus %s: unexpected error in the connection task", self.where)
            finally:
                self._client = None
                self._connected.clear()
            # A connection that held for a while starts the backoff afresh; one that drops at once keeps backing off.
            if connected_at_s is not None and time.monotonic() - connected_at_s >= self._backoff.max_s:
                self._backoff.reset()
            await asyncio.sleep(self._backoff.next_delay_s())

    def _on_connected(self, client: aiomqtt.Client) -> None:
        self._client = client
        self._connected.set()
        self.counters["connects"] += 1
        if self.counters["connects"] > 1:
            self.counters["reconnects"] += 1
        logger.info("neighbour bus connected to %s, publishing on %s, subscribed to %s",
                    self.where, self.topic, self.subscription)

    def _on_lost(self, connected_at_s: float | None, exc: Exception) -> None:
        if connected_at_s is None:
            self.counters["connect_failures"] += 1
            self._log.warning("connect", "neighbour bus cannot connect to %s: %s; retrying", self.where, exc)
        else:
            self.counters["disconnects"] += 1
            cause = f" ({exc.__cause__})" if exc.__cause__ is not None else ""
            logger.warning("neighbour bus lost its connection to %s: %s%s; reconnecting", self.where, exc, cause)

    def _received(self, message: aiomqtt.Message) -> None:
        if message.retain:
            self.counters["retained_ignored"] += 1
            self._log.warning("retained", "neighbour bus %s: ignored a retained message on %s",
                              self.where, message.topic)
            return
        self.table.offer(message.payload, source=f"{self.where} topic {message.topic}")

    async def _sender_loop(self) -> None:
        while True:
            await self._send(await self._queue.get())

    async def _send(self, data: bytes) -> None:
        client = self._client
        if client is None:
            self._dropped("not connected")
            return
        try:
            async with asyncio.timeout(self._publish_timeout_s):
                await client.publish(self.topic, data, qos=0)
        except aiomqtt.MqttError as exc:
            if getattr(exc, "rc", None) == MQTT_ERR_NO_CONN:
                self._dropped("connection lost")
            else:
                self.counters["send_errors"] += 1
                self._log.warning("send", "neighbour bus %s: publish failed: %s", self.where, exc)
        except TimeoutError:
            self.counters["send_errors"] += 1
            self._log.warning("send", "neighbour bus %s: publish took over %.1f s; dropped",
                              self.where, self._publish_timeout_s)
        except Exception as exc:  # not the network: logged, and the caller's loop goes on
            self.counters["send_errors"] += 1
            self._log.log(logging.ERROR, "send_bug", "neighbour bus %s: publish failed: %r", self.where, exc)
        else:
            self.counters["sent"] += 1

    def _dropped(self, why: str) -> None:
        self.counters["publish_dropped"] += 1
        self._log.warning("dropped", "neighbour bus %s: message dropped (%s)", self.where, why)

    def _check_open(self) -> None:
        if not self._tasks:
            raise RuntimeError(f"neighbour bus {self.where} is not open (use it as `async with`)")

    async def publish(self, msg: NeighbourMessage) -> None:
        self._check_outgoing(msg)
        self._check_open()
        await self._send(encode(msg, self._key))

    def publish_nowait(self, msg: NeighbourMessage) -> None:
        self._check_outgoing(msg)
        self._check_open()
        if self._client is None:
            self._dropped("not connected")
            return
        try:
            self._queue.put_nowait(encode(msg, self._key))
        except asyncio.QueueFull:
            self._dropped("send queue full")
