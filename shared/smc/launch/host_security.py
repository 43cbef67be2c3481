"""The secure profile of a deployment over many hosts (smc.launch.hosts): mutual TLS on
every link, routers' links too, a user and password per service, and on every router
the access control for the sessions it serves.

The mission's profile (security.make_profile: a CA, a certificate, user and password per
service) and, for each host's router, a certificate of the same CA (CN = the host's name,
valid for its address and loopback) that it shows to its clients and to the routers it
links to, and a password (user = the host's name) for the links it opens.

Each router enforces the access control for its own sessions: its host's processes
(the secure profile's subjects: user AND certificate, security.access_control), and each
linked router's link, a subject of its own that may put, reply and hold liveliness
tokens only where the processes behind that link may (security.writes): the ground's
router takes from vehicle 0's host only vehicle 0's states, truths, looks and health, so
a vehicle host that is taken over cannot command another vehicle nor speak for it.
Zenoh 1.10 identifies a linked router by the CN of the certificate its TLS link showed
(both ends see the other's) and, at the end that accepted the link, by the user it
logged in with too (its usrpwd authenticates only the end that opens a link).
"""

from __future__ import annotations

import secrets
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from smc.launch import security
from smc.launch.hosts import Hosts
from smc.runtime import roles
from smc.runtime.bus import Keys


@dataclass
class HostsProfile:
    """A multi-host mission's secrets on disk: the mission's profile and each router's."""

    mission: security.Profile  # the CA, a certificate, user and password per process
    routers: dict[str, security.Identity]  # host -> its router's certificate (CN = host)
    passwords: dict[str, str] = field(repr=False)  # host -> its router's (user = host)
    dictionaries: dict[str, Path] = field(default_factory=dict)  # host -> its usrpwd file

    @property
    def ca_cert(self) -> Path:
        return self.mission.certs.ca_cert


def make_hosts_profile(hosts: Hosts, dir: Path, days: int = 7) -> HostsProfile:
    """Everything the hosts of a secure mission need, under dir (mode 0700; every file
    0600): the mission's profile (dir/tls, dir/passwords), a certificate and a password
    per router, and each router's usrpwd dictionary dir/passwords-<host> (its processes,
    and the routers that connect to it). If any of it fails, what it wrote is removed."""
    dir = Path(dir).resolve()
    new = not dir.exists()
    profile = security.make_profile(dir, hosts.mission, hosts.vehicles, days=days,
                                    autopilot=hosts.autopilot, optional=hosts.optional)
    try:
        routers = {h.name: security.router_certificate(
            profile.certs, h.name, tuple(dict.fromkeys((h.address, "127.0.0.1", "localhost"))),
            days) for h in hosts.hosts}
        passwords = {h.name: secrets.token_urlsafe(24) for h in hosts.hosts}
        dictionaries = {}
        for h in hosts.hosts:
            users = {roles.process_name(r, i): profile.credentials[roles.process_name(r, i)]
                     for r, i in hosts.processes(h.name)}
            users.update({o.name: passwords[o.name] for o in hosts.hosts
                          if h.name in o.connect})
            dictionaries[h.name] = security.write_private(
                dir / f"passwords-{h.name}", "".join(f"{u}:{p}\n" for u, p in users.items()))
    except BaseException:
        if new:
            shutil.rmtree(dir, ignore_errors=True)
        raise
    return HostsProfile(profile, routers, passwords, dictionaries)


def router_extra(hosts: Hosts, profile: HostsProfile, name: str) -> dict:
    """What host `name`'s router adds to its config: its own certificate for its
    listeners and for the links it opens (mutual TLS), its dictionary, its user and
    password for the routers it connects to, its access control."""
    me = profile.routers[name]
    extra = profile.mission.router_extra(me, profile.dictionaries[name],
                                         host_access_control(hosts, name))
    extra["transport"]["link"]["tls"].update(connect_certificate=str(me.cert),
                                             connect_private_key=str(me.key))
    if hosts.host(name).connect:
        extra["transport"]["auth"]["usrpwd"].update(user=name,
                                                    password=profile.passwords[name])
    return extra


def host_access_control(hosts: Hosts, name: str) -> dict:
    """The `access_control` block of host `name`'s router (module doc)."""
    keys = Keys(hosts.mission)
    parties: dict[str, tuple[dict, dict[str, list[str]]]] = {}
    for role, ident in hosts.processes(name):
        user = roles.process_name(role, ident)
        parties[user] = ({"usernames": [user], "cert_common_names": [user]},
                         security.writes(keys, role, ident))
    for peer in hosts.neighbours(name):
        may: dict[str, list[str]] = {}
        for host in hosts.behind(name, peer):
            for role, ident in hosts.processes(host):
                for kind, key_exprs in security.writes(keys, role, ident).items():
                    have = may.setdefault(kind, [])
                    have += [k for k in key_exprs if k not in have]
        who: dict = {"cert_common_names": [peer]}
        if name in hosts.host(peer).connect:  # it opened the link: it showed its user
            who = {"usernames": [peer], **who}
        parties[f"router-{peer}"] = (who, may)
    return security.acl_block(parties)
