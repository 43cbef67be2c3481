"""Hosts in Linux network namespaces on one machine (`smc run --hosts`, root only): one
namespace for the ground station and one per vehicle host, each vehicle's linked to the
ground's by a veth pair (a star, as radios to a ground station), the ground ends on one
bridge. Addresses live only inside the namespaces made here: the ground `SUBNET.1`,
vehicle host k `SUBNET.(10 + k)`, each namespace with its own loopback up.

A datalink cut is the vehicle's veth taken down (`cut`) and up again (`restore`): the
kernel here has no netem, so delay and loss stay with the in-process simulator's network.

Everything made here is named `smc<run>...` (run: the making process's pid), so `down`
removes exactly it, also after a failure half-way through `up`; and `sweep` removes what a
killed run left (namespaces of a pid no longer alive). `ip netns del` removes a namespace's
links with it.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass, field

SUBNET = "10.77.0"
NAME = re.compile(r"^smc(\d+)-(\w+)$")  # smc<pid>-<host>


class NetnsError(RuntimeError):
    """Namespaces cannot be made here (not root, no `ip`), or a step failed: one line."""


def check_can() -> None:
    """NetnsError unless this process can make network namespaces."""
    if os.geteuid() != 0:
        raise NetnsError("--hosts: network namespaces need root (run as root, or without "
                         "--hosts for one loopback)")
    if shutil.which("ip") is None:
        raise NetnsError("--hosts: no `ip` command (iproute2) on this machine")


@dataclass
class Netns:
    """The namespaces of a mission's hosts: `hosts[0]` the ground station, every other a
    vehicle host linked to it."""

    hosts: list[str]
    run: str = field(default_factory=lambda: str(os.getpid()))
    made: list[str] = field(default_factory=list)  # namespaces made, in order
    cuts: set[str] = field(default_factory=set)  # vehicle hosts whose link is down now

    def __post_init__(self) -> None:
        if len(self.hosts) < 2 or len(set(self.hosts)) != len(self.hosts):
            raise ValueError("hosts: expected a ground station and vehicle hosts, unique")
        for h in self.hosts:
            if not re.fullmatch(r"[a-z][a-z0-9]{0,7}", h):
                raise ValueError(f"host {h!r}: expected a short plain name (a-z, 0-9)")

    # -- names ------------------------------------------------------------------------------
    def ns(self, host: str) -> str:
        return f"smc{self.run}-{host}"

    def _veth(self, k: int, side: str) -> str:
        return f"s{self.run}{side}{k}"  # <= 15 characters: s + pid + side + k

    @property
    def _bridge(self) -> str:
        return f"s{self.run}br"

    def address(self, host: str) -> str:
        k = self.hosts.index(host)
        return f"{SUBNET}.1" if k == 0 else f"{SUBNET}.{10 + k - 1}"

    def prefix(self, host: str) -> list[str]:
        """A command's argv prefix that runs it in the host's namespace."""
        return ["ip", "netns", "exec", self.ns(host)]

    # -- make and remove ----------------------------------------------------------------------
    def up(self) -> Netns:
        """Make every namespace and link; on a failure remove what was made and raise."""
        check_can()
        sweep()
        ground = self.ns(self.hosts[0])
        try:
            for h in self.hosts:
                _ip("netns", "add", self.ns(h))
                self.made.append(self.ns(h))
                _ip("-n", self.ns(h), "link", "set", "lo", "up")
            _ip("-n", ground, "link", "add", self._bridge, "type", "bridge")
            _ip("-n", ground, "addr", "add", f"{self.address(self.hosts[0])}/24", "dev",
                self._bridge)
            _ip("-n", ground, "link", "set", self._bridge, "up")
            for k, h in enumerate(self.hosts[1:]):
                far, near = self._veth(k, "v"), self._veth(k, "g")
                # made inside the vehicle's namespace: no link ever exists outside them
                _ip("-n", self.ns(h), "link", "add", far, "type", "veth", "peer", "name",
                    near, "netns", ground)
                _ip("-n", self.ns(h), "addr", "add", f"{self.address(h)}/24", "dev", far)
                _ip("-n", self.ns(h), "link", "set", far, "up")
                _ip("-n", ground, "link", "set", near, "master", self._bridge)
                _ip("-n", ground, "link", "set", near, "up")
        except BaseException:
            self.down()
            raise
        return self

    def down(self) -> None:
        """Remove every namespace made (their links go with them); never raises."""
        for ns in reversed(self.made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self.made.clear()

    def __enter__(self) -> Netns:
        return self.up()

    def __exit__(self, *exc) -> None:
        self.down()

    # -- the datalink -------------------------------------------------------------------------
    def cut(self, host: str) -> None:
        """Take the vehicle host's datalink down (its end of the veth)."""
        self._link(host, "down")
        self.cuts.add(host)

    def restore(self, host: str) -> None:
        self._link(host, "up")
        self.cuts.discard(host)

    def _link(self, host: str, state: str) -> None:
        k = self.hosts.index(host)
        if k == 0:
            raise ValueError("the ground station has no one datalink to cut")
        _ip("-n", self.ns(host), "link", "set", self._veth(k - 1, "v"), state)


def namespaces() -> list[str]:
    done = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    return [line.split()[0] for line in done.stdout.splitlines() if line.strip()]


def sweep() -> list[str]:
    """Remove the namespaces of runs whose process is gone (a killed `smc run --hosts`)."""
    gone = []
    for ns in namespaces():
        m = NAME.match(ns)
        if m and not _alive(int(m.group(1))):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
            gone.append(ns)
    return gone


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {done.stderr.strip() or done.returncode}")
