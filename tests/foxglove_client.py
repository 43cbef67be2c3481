"""A Foxglove WebSocket client written from the protocol, as Foxglove's app speaks it: the
`foxglove.sdk.v1` subprotocol, JSON `advertise` of channels, `subscribe`, binary message
data frames (opcode 0x01, subscription id u32 LE, log time u64 LE, payload), payloads
decoded with the advertised schema (protobuf FileDescriptorSet, base64) by the protobuf
package, or as JSON. It imports nothing of the project or of foxglove-sdk."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import time
from dataclasses import dataclass, field

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


@dataclass
class Received:
    channels: dict[int, dict] = field(default_factory=dict)  # id -> advertised channel
    messages: list[tuple[str, int, object]] = field(default_factory=list)  # topic, ns, msg
    server_info: dict | None = None

    def of(self, topic: str) -> list[tuple[int, object]]:
        return [(ns, m) for t, ns, m in self.messages if t == topic]

    def topics(self) -> dict[str, str]:
        return {c["topic"]: c.get("schemaName", "") for c in self.channels.values()}


def _decoder(channel: dict):
    if channel["encoding"] == "json":
        return lambda data: json.loads(data)
    if channel["encoding"] != "protobuf":
        raise ValueError(f"unexpected encoding {channel['encoding']!r}")
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    return cls.FromString


def decode(message):
    """A foxglove-sdk message back through its own schema, by the protobuf package."""
    schema = type(message).get_schema()
    return _decoder({"encoding": "protobuf", "schemaName": schema.name,
                     "schema": base64.b64encode(schema.data)})(message.encode())


async def _listen(url: str, seconds: float, want: set[str] | None, connect_timeout: float,
                  got: Received) -> None:
    deadline = time.monotonic() + connect_timeout
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)
    async with ws:
        if ws.subprotocol != SUBPROTOCOL:
            raise AssertionError(f"server chose subprotocol {ws.subprotocol!r}")
        decoders, subs, next_id = {}, {}, 1
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=left)
            except TimeoutError:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    got.server_info = msg
                elif msg["op"] == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        got.channels[ch["id"]] = ch
                        if want is None or ch["topic"] in want:
                            decoders[ch["id"]] = _decoder(ch)
                            subs[next_id] = ch["id"]
                            new.append({"id": next_id, "channelId": ch["id"]})
                            next_id += 1
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif frame[0] == MESSAGE_DATA:
                sub, ns = struct.unpack_from("<IQ", frame, 1)
                ch = subs[sub]
                got.messages.append((got.channels[ch]["topic"], ns,
                                     decoders[ch](frame[13:])))


def listen(url: str, seconds: float, want: set[str] | None = None,
           connect_timeout: float = 30.0) -> Received:
    """Connect (retrying until the server is up), subscribe to every advertised channel
    (or those in `want`) and collect what comes for `seconds`."""
    got = Received()
    asyncio.run(_listen(url, seconds, want, connect_timeout, got))
    return got
