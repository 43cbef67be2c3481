"""`make bench`'s live-view line: `smc run` with and without the viewer (`--live`), the
viewer serving a Foxglove client subscribed to every channel for the whole mission, side
by side: replans and states kept, tracking error and wall time."""

from __future__ import annotations

import asyncio
import json
import threading

from smc.app.benchmarks import run_rtf
from smc.launch.processes import free_port


def live_cost(speed: float = 20.0, vehicles: int = 4, duration: float = 600.0) -> list[dict]:
    """run_rtf without, then with, the live view and a client of it."""
    rows = [dict(run_rtf(vehicles, duration, speed), how="without --live", speed=speed)]
    port = free_port()
    client = _Client(f"ws://127.0.0.1:{port}")
    client.start()
    r = run_rtf(vehicles, duration, speed, live=port)
    client.stop.set()
    client.join(timeout=10)
    rows.append(dict(r, how="with --live and a Foxglove client on every channel",
                     speed=speed, frames=client.frames, mb=client.bytes / 1e6))
    return rows


class _Client(threading.Thread):
    """Subscribes to every channel the server advertises and counts what comes."""

    def __init__(self, url: str):
        super().__init__(daemon=True)
        self.url, self.frames, self.bytes = url, 0, 0
        self.stop = threading.Event()

    def run(self) -> None:
        asyncio.run(self._listen())

    async def _listen(self) -> None:
        import websockets

        while not self.stop.is_set():
            try:
                ws = await websockets.connect(self.url, subprotocols=["foxglove.sdk.v1"],
                                              max_size=None)
                break
            except OSError:
                await asyncio.sleep(0.2)
        else:
            return
        async with ws:
            sub = 0
            while not self.stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), timeout=0.5)
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get("op") == "advertise":
                        subs = [{"id": (sub := sub + 1), "channelId": c["id"]}
                                for c in msg["channels"]]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    self.frames += 1
                    self.bytes += len(frame)
