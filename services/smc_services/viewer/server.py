"""The viewer's Foxglove WebSocket server (foxglove-sdk): one per process, outliving the
mission runs it shows, on its own foxglove Context; a channel per topic of
`smc.view.scene.TOPICS`, each of its well-known schema (protobuf) or JSON schema."""

from __future__ import annotations

import logging

import foxglove
from foxglove import channels

from smc.view.scene import STATUS_SCHEMA, TOPICS

log = logging.getLogger(__name__)

_SERVERS: dict[tuple[str, int], LiveServer] = {}


class LiveServer:
    def __init__(self, host: str, port: int):
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="smc-search", host=host, port=port,
                                                context=self.context)
        except RuntimeError as e:  # FoxgloveError: the port taken, an unknown host
            raise ValueError(f"viewer: cannot serve on {host}:{port}: "
                             f"{str(e).removeprefix('FoxgloveError: ')}") from None
        self.host, self.port = host, self.server.port
        self._channels: dict[str, object] = {}
        for topic in TOPICS:
            if "<" not in topic:  # the per-vehicle ones are made as vehicles appear
                self.channel(topic)

    def channel(self, topic: str):
        ch = self._channels.get(topic)
        if ch is None:
            schema = TOPICS.get(topic) or TOPICS[_pattern(topic)]
            if schema == "json":
                ch = foxglove.Channel(topic, schema=STATUS_SCHEMA, context=self.context)
            else:
                ch = getattr(channels, schema.__name__ + "Channel")(topic, context=self.context)
            self._channels[topic] = ch
        return ch

    def publish(self, topic: str, msg, ns: int) -> None:
        self.channel(topic).log(msg, log_time=ns)

    def close(self) -> None:
        self.server.stop()
        _SERVERS.pop((self.host, self.port), None)


def _pattern(topic: str) -> str:
    """/vehicle/3/fix -> /vehicle/<i>/fix"""
    parts = topic.split("/")
    return "/".join("<i>" if p.isdigit() else p for p in parts)


def live_server(host: str, port: int) -> LiveServer:
    """The process's server on (host, port), started at the first call (port 0: a free
    one, then said in the log)."""
    for (h, p), srv in _SERVERS.items():
        if h == host and (port in (0, p)):
            return srv
    srv = LiveServer(host, port)
    _SERVERS[(host, srv.port)] = srv
    log.info("Foxglove live view on ws://%s:%d (open it in Foxglove: Open connection, "
             "Foxglove WebSocket)", host, srv.port)
    return srv
