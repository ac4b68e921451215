"""A datagram through asyncio's UDP endpoint: its default 256 KiB receive buffer against ours (fit_receive_size).

    python benchmarks/bench_receive.py            # runs/bench-receive-*/receive.json
    python benchmarks/bench_receive.py --update   # benchmarks/results/receive.json

Real loopback sockets: ``--datagrams`` datagrams of each size are queued in a socket, 500 at a time, and an asyncio
endpoint reads them, once with asyncio's buffer (``recvfrom(256 * 1024)``) and once with ``fit_receive_size``'s 65,507
bytes, in ``--rounds`` alternating rounds (the order flips each round). Figures: CPU µs per datagram (process time,
the protocol does nothing but count), the medians per variant and the median of the paired ratios default / ours.
The sizes are a tick of telemetry (200 bytes, uav-sim's and ArduPilot's coalesced streams are 150-400), a neighbour
message (260) and a full Ethernet-sized datagram (1,400). Prints figures and writes JSON; asserts nothing about
time.
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args, write  # noqa: E402

from mavlink_common.receive import MAX_UDP_PAYLOAD_BYTES, fit_receive_size  # noqa: E402


async def _read_all(datagrams: list[bytes], fitted: bool, batch: int = 500) -> float:
    """CPU seconds per datagram for an endpoint to read ``datagrams``, queued ``batch`` at a time (within the
    socket's buffer) while it waits; the sending is not counted."""
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    receiver.bind(("127.0.0.1", 0))
    receiver.setblocking(False)
    state = {"count": 0, "want": 0, "done": asyncio.Event()}

    class Count(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr) -> None:
            state["count"] += 1
            if state["count"] == state["want"]:
                state["done"].set()

    transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(Count, sock=receiver)
    if fitted:
        fit_receive_size(transport)
    cpu_s = 0.0
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
            for lo in range(0, len(datagrams), batch):
                part = datagrams[lo:lo + batch]
                state["want"], state["done"] = state["count"] + len(part), asyncio.Event()
                for data in part:  # queued before the loop runs again: the endpoint reads them in one go
                    sender.sendto(data, receiver.getsockname())
                start = time.process_time()
                await asyncio.wait_for(state["done"].wait(), 60)
                cpu_s += time.process_time() - start
    finally:
        transport.close()
    return cpu_s / len(datagrams)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--rounds", type=int, default=5, help="alternating rounds per size")
    p.add_argument("--datagrams", type=int, default=4000, help="datagrams per run (queued 500 at a time)")
    p.add_argument("--sizes", default="200,260,1400", help="datagram sizes, bytes")
    args = parse_args(p)
    figures: dict[str, object] = {"rounds": args.rounds, "datagrams": args.datagrams,
                                  "fitted_buffer_bytes": MAX_UDP_PAYLOAD_BYTES, "asyncio_buffer_bytes": 256 * 1024}
    for size in (int(x) for x in args.sizes.split(",")):
        datagrams = [bytes([k % 251]) * size for k in range(args.datagrams)]
        runs: dict[str, list[float]] = {"asyncio": [], "fitted": []}
        for r in range(args.rounds):
            for name in ("asyncio", "fitted") if r % 2 == 0 else ("fitted", "asyncio"):
                runs[name].append(asyncio.run(_read_all(datagrams, name == "fitted")) * 1e6)
        ratios = [a / f for a, f in zip(runs["asyncio"], runs["fitted"], strict=True)]
        figures |= {f"size{size}_asyncio_cpu_us": statistics.median(runs["asyncio"]),
                    f"size{size}_fitted_cpu_us": statistics.median(runs["fitted"]),
                    f"size{size}_median_paired_ratio": statistics.median(ratios),
                    f"size{size}_runs_us": runs}
        print(f"{size}-byte datagrams: asyncio's buffer {figures[f'size{size}_asyncio_cpu_us']:.1f} µs of CPU each, "
              f"fitted {figures[f'size{size}_fitted_cpu_us']:.1f} µs; median paired ratio "
              f"{figures[f'size{size}_median_paired_ratio']:.2f}x", flush=True)
    print(f"wrote {write('receive', figures)}")


if __name__ == "__main__":
    main()
