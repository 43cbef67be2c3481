"""`make bench`'s live-view line: `smc run` with and without the viewer (`--live`), the
viewer serving a Foxglove client subscribed to every channel for the whole mission, side
by side: replans and states kept, tracking error and wall time."""

from __future__ import annotations

import asyncio
import json
import multiprocessing as mp
import os

from smc.app.benchmarks import run_rtf
from smc.launch.processes import free_port


def live_cost(speed: float = 20.0, vehicles: int = 4, duration: float = 600.0,
              pairs: int = 1) -> list[dict]:
    """run_rtf without, then with, the live view and a client of it (`pairs` times, in
    the order ABBA...: a drift of the machine's load falls on both alike).

    The client stands in for Foxglove on the operator's computer: on this one machine it
    is a process of its own under SCHED_IDLE (it runs only on a core nothing else wants;
    the server drops what a slow client has not taken, so it never holds the viewer up);
    the viewer runs at its role's priority (roles.Role.nice)."""
    rows = []
    for k in range(2 * pairs):
        live = (k % 4) in (1, 2)
        if not live:
            rows.append(dict(run_rtf(vehicles, duration, speed), how="without --live",
                             speed=speed))
            continue
        port = free_port()
        client = _Client(f"ws://127.0.0.1:{port}")
        client.start()
        r = run_rtf(vehicles, duration, speed, live=port)
        frames, size = client.finish()
        rows.append(dict(r, how="with --live and a Foxglove client on every channel",
                         speed=speed, frames=frames, mb=size / 1e6))
    return rows


def cost_line(rows: list[dict]) -> str:
    """What the view cost, from live_cost's rows at one speed: the states and the replans
    kept with it minus without, pair by pair (each pair's two runs back to back), with the
    share of the cores the host took in each run of the pair (a starved run loses states
    whatever it runs: smc.app.machine), against the spread of the runs without it; and the
    tracking error p99 of either."""
    pairs = [rows[k:k + 2] for k in range(0, len(rows) - 1, 2)]
    said, replans = [], []
    for p in pairs:
        live, bare = (next(r for r in p if ("frames" in r) == w) for w in (True, False))
        d = live["states"] - bare["states"]
        said.append(f"{d:+d} ({100 * d / live['states_due']:+.1f} %; host took "
                    f"{100 * bare['stolen']:.0f} / {100 * live['stolen']:.0f} %)")
        replans.append(f"{live['replans'] - bare['replans']:+d}")
    bare = [r["states"] for r in rows if "frames" not in r]
    p99 = {w: [r["tracking_p99"] for r in rows if ("frames" in r) == w] for w in (True, False)}
    return (f"live view at x{rows[0]['speed']:g}: states kept with it minus without, pair "
            f"by pair: {', '.join(said)}; the runs without it spread over "
            f"{max(bare) - min(bare)} states; replans with minus without {', '.join(replans)}"
            f"; tracking p99 {min(p99[True]):.2f}-{max(p99[True]):.2f} ft with it, "
            f"{min(p99[False]):.2f}-{max(p99[False]):.2f} ft without")


class _Client:
    """A process that subscribes to every channel the server advertises and counts what
    comes, under SCHED_IDLE (Foxglove, elsewhere)."""

    def __init__(self, url: str):
        ctx = mp.get_context("spawn")
        self._stop = ctx.Event()
        self._out, child = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_client_main, args=(url, self._stop, child),
                                 daemon=True)

    def start(self) -> None:
        self._proc.start()

    def finish(self) -> tuple[int, int]:
        """Stop it: (messages, bytes) it got."""
        self._stop.set()
        got = self._out.recv() if self._out.poll(15) else (0, 0)
        self._proc.join(timeout=5)
        if self._proc.is_alive():
            self._proc.kill()
        return got


def _client_main(url: str, stop, out) -> None:
    _idle()
    counts = [0, 0]
    asyncio.run(_listen(url, stop, counts))
    out.send(tuple(counts))


def _idle() -> None:
    """This process (and the threads it starts) on the CPU only when no other process
    wants it: SCHED_IDLE, whose tasks any other preempts at once; nice 19 where it is
    refused."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):  # not Linux, or a sandbox's seccomp filter
        os.nice(19)


async def _listen(url: str, stop, counts: list[int]) -> None:
    import websockets

    while not stop.is_set():
        try:
            ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1"],
                                          max_size=None)
            break
        except OSError:
            await asyncio.sleep(0.2)
    else:
        return
    async with ws:
        sub = 0
        while not stop.is_set():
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
                counts[0] += 1
                counts[1] += len(frame)
