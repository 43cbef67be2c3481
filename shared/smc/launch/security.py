"""The secure profile of a mission over Zenoh: mutual TLS links, a certificate, user and
password per service, and access control on the router so that every key the services
publish has one writer (only the coordinator commands vehicles, only vehicle-sim i states
vehicle i); what the router denies is logged, capped, and counted (smc.launch.denials).

Configuration only: it writes certificates (with the `openssl` command line; the
`cryptography` package is not a dependency), the router's password dictionary, and
returns the dicts that `zenoh_bus.router_config` / `client_config` merge (`**extra`).
Every file it writes is mode 0600, every folder it makes 0700; no password is logged.

Identity: a CA signs the router's certificate and one client certificate per service
(CN = its user, extendedKeyUsage clientAuth); the router requires one (`enable_mtls`).
Each service is one access-control subject: its user name AND its certificate's CN (Zenoh
ANDs the properties of a subject), so a stolen password shown with another service's key,
or the reverse, matches no subject and everything that session sends is denied.

Access control (router side, on what it receives from each client):
  default_permission "deny"; every service may declare subscribers, queryables and
  liveliness subscribers, query, and receive everything (egress); each may put/delete only
  on its own keys (`writes`), reply only where it answers (the station: mission/start),
  and declare only its own liveliness token. A key missing from `writes` has no writer at
  all: a service that publishes a new key must be given it there.
  Why deny by default: Zenoh applies a rule to a message only when the rule's key
  expression *includes* the message's key, so with "allow" by default a put on `smc/m/**`
  or `smc/m/vehicle/0/*` passed a deny on `smc/m/vehicle/*/command` and reached the
  vehicle (measured, zenoh 1.10.2); and a deny always beats an allow, so "deny everyone,
  allow the coordinator" blocked the coordinator too. An allow list of owned keys has
  neither hole.

    python -m smc.launch.security DIR --mission NAME --vehicles N [--host ADDR ...]
writes a deployment's certificates, passwords and one Zenoh config per process.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import os
import secrets
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from smc import scenario as scenarios
from smc.runtime import rate_limits, roles
from smc.runtime.bus import Keys

MEET = ["declare_subscriber", "declare_queryable", "query", "declare_liveliness_subscriber",
        "liveliness_query"]  # every service may listen and ask, in both directions
DELIVER = ["put", "delete", "reply", "liveliness_token"]  # every service may receive
ADV = "**/@adv/**"  # Zenoh's advanced pub/sub: `**` matches no verbatim chunk (`@adv`)
EC_KEY = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]  # P-256


def service_users(n_vehicles: int, autopilot: str = "sim",
                  optional: tuple[str, ...] = ()) -> list[str]:
    """The Zenoh user of every process of a mission: its process name (smc.runtime.roles)."""
    return [roles.process_name(r, i)
            for r, i in roles.processes(n_vehicles, autopilot, optional)]


def writes(keys: Keys, role: str, ident: int = 0) -> dict[str, list[str]]:
    """What a process may send the router, by message kind: its own keys, nothing else."""
    put = roles.role(role).publishes(keys, ident)
    if role == "station":  # announces the start, answers late joiners' queries for it
        return {"put": put, "reply": [keys.start()]}
    # a key kept with history (roles.Role.kept, Bus.declare_publisher): Zenoh's advanced
    # publisher puts heartbeats, declares a token and answers from its cache under
    # KEY/@adv/...; the cached samples it answers with are replies on KEY itself
    kept = roles.role(role).kept
    held = kept(keys, ident) if kept else []
    adv = [f"{k}/@adv/**" for k in held]
    return {k: v for k, v in {"put": put + adv, "reply": held + adv,
                              "liveliness_token": [keys.alive(role, ident), *adv]}.items()
            if v}


def access_control(mission: str, n_vehicles: int, autopilot: str = "sim",
                   optional: tuple[str, ...] = ()) -> dict:
    """The router's `access_control` block for one mission of n_vehicles (module doc)."""
    keys = Keys(mission)
    # a subject per service: its user name AND its certificate's CN (Zenoh ANDs the
    # properties of a subject), so a password without the key, or the reverse, is no one
    parties = {}
    for role, ident in roles.processes(n_vehicles, autopilot, optional):
        user = roles.process_name(role, ident)
        parties[user] = ({"usernames": [user], "cert_common_names": [user]},
                         writes(keys, role, ident))
    return acl_block(parties)


def acl_block(parties: dict[str, tuple[dict, dict[str, list[str]]]]) -> dict:
    """An `access_control` block, deny by default, for `parties`: id -> (its subject's
    properties, e.g. usernames and cert_common_names; what it may send, by kind, as
    `writes` gives it). Every party may meet and receive (MEET, DELIVER); nobody else
    anything. (smc.launch.host_security gives a linked router's link a party of its own.)"""
    rules = [
        _rule("meet", MEET, ["**", ADV], ["ingress", "egress"]),
        _rule("deliver", DELIVER, ["**", ADV], ["egress"]),
    ]
    subjects = [{"id": who, **props} for who, (props, _) in parties.items()]
    policies = [{"id": "services", "rules": ["meet", "deliver"], "subjects": list(parties)}]
    for who, (_, may) in parties.items():
        ids = []
        for kind, key_exprs in may.items():
            messages = ["put", "delete"] if kind == "put" else [kind]
            ids.append(f"{who}/{kind}")
            rules.append(_rule(ids[-1], messages, key_exprs, ["ingress"]))
        if ids:  # a linked router's link may carry nothing but listening
            policies.append({"id": who, "rules": ids, "subjects": [who]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


@dataclass
class Identity:
    """A TLS identity the CA signed: a certificate and its private key."""

    cert: Path
    key: Path


@dataclass
class Certificates:
    ca_cert: Path
    ca_key: Path
    router_cert: Path
    router_key: Path
    clients: dict[str, Identity] = field(default_factory=dict)  # user -> its own (CN = user)


@dataclass
class Profile:
    """A mission's secrets on disk, and the config fragments that use them."""

    dir: Path
    mission: str
    n_vehicles: int
    certs: Certificates
    passwords: Path  # the router's usrpwd dictionary: `user:password` lines
    credentials: dict[str, str] = field(repr=False)  # user -> password
    autopilot: str = "sim"  # what flies the vehicles: their simulators, or bridges
    optional: tuple[str, ...] = ()  # the optional roles it has users for (the viewer)

    def router_extra(self, me: Identity | None = None, passwords: Path | None = None,
                     acl: dict | None = None) -> dict:
        """The router's TLS, password dictionary and access control: the mission's
        router's; one host's router of many (smc.launch.host_configs) gives its own
        certificate, dictionary and access-control block."""
        me = me or Identity(self.certs.router_cert, self.certs.router_key)
        return {
            "transport": {
                "link": {"tls": {"listen_certificate": str(me.cert),
                                 "listen_private_key": str(me.key),
                                 "root_ca_certificate": str(self.certs.ca_cert),
                                 "enable_mtls": True}},  # a client must show a cert of the CA
                "auth": {"usrpwd": {"dictionary_file": str(passwords or self.passwords)}},
            },
            "access_control": acl or access_control(self.mission, self.n_vehicles,
                                                    self.autopilot, self.optional),
        }

    def client_extra(self, user: str | None) -> dict:
        """TLS (the CA to check the router against) with the user's own certificate, and
        its password; user None: TLS only, neither (what an outsider has)."""
        tls: dict = {"root_ca_certificate": str(self.certs.ca_cert)}
        transport: dict = {"link": {"tls": tls}}
        if user is not None:
            if user not in self.credentials:
                raise KeyError(f"no credentials for user {user!r}; the profile has "
                               f"{', '.join(self.credentials)}")
            me = self.certs.clients[user]
            tls.update(enable_mtls=True, connect_certificate=str(me.cert),
                       connect_private_key=str(me.key))
            transport["auth"] = {"usrpwd": {"user": user,
                                            "password": self.credentials[user]}}
        return {"transport": transport}


def make_profile(dir: Path, mission: str, n_vehicles: int,
                 hosts: tuple[str, ...] = ("127.0.0.1", "localhost"),
                 days: int = 7, autopilot: str = "sim",
                 optional: tuple[str, ...] = ()) -> Profile:
    """CA, router certificate for `hosts`, a certificate and a random password per
    service, the router's password file: everything a secure mission needs, under dir.
    If any of it fails, what this call wrote is removed (a half profile, or a CA key
    left behind, is worse than none) and the error says what failed."""
    Keys(mission)  # a clear error for a bad mission name
    dir = Path(dir).resolve()  # configs name files by absolute path
    new = not dir.exists()
    users = service_users(n_vehicles, autopilot, optional)
    passwords = dir / "passwords"
    try:
        _private_dir(dir)
        certs = make_certificates(dir / "tls", hosts, days, users)
        credentials = {u: secrets.token_urlsafe(24) for u in users}
        write_private(passwords, "".join(f"{u}:{p}\n" for u, p in credentials.items()))
    except BaseException:
        _remove(passwords)
        if new:
            shutil.rmtree(dir, ignore_errors=True)
        raise
    return Profile(dir, mission, n_vehicles, certs, passwords, credentials, autopilot,
                   optional)


def make_certificates(dir: Path, hosts: tuple[str, ...] = ("127.0.0.1", "localhost"),
                      days: int = 7, users: list[str] | tuple[str, ...] = ()) -> Certificates:
    """A CA, a router certificate it signs, valid for `hosts` (IP or DNS subjectAltNames;
    Zenoh's TLS client checks the address it connects to against them), and a client
    certificate per user (CN = the user: the router's access control checks it beside
    the password). Every file 0600; on failure none of the files it names is left."""
    openssl = _openssl_path()
    san = _san(hosts)
    dir = _private_dir(dir)
    c = Certificates(dir / "ca-cert.pem", dir / "ca-key.pem", dir / "router-cert.pem",
                     dir / "router-key.pem",
                     {u: Identity(dir / f"{u}-cert.pem", dir / f"{u}-key.pem") for u in users})
    try:
        _openssl(openssl, "req", "-x509", *EC_KEY, "-keyout", c.ca_key, "-out", c.ca_cert,
                 "-days", days, "-sha256", "-subj", "/CN=smc-search CA",
                 "-addext", "basicConstraints=critical,CA:TRUE",
                 "-addext", "keyUsage=critical,keyCertSign,cRLSign")
        _protect(c.ca_cert, c.ca_key)
        _issue(openssl, c, Identity(c.router_cert, c.router_key), hosts[0],
               f"subjectAltName={san}\nextendedKeyUsage=serverAuth\n", days)
        for user, me in c.clients.items():
            _issue(openssl, c, me, user, "extendedKeyUsage=clientAuth\n", days)
    except BaseException:
        _remove(c.ca_cert, c.ca_key, c.router_cert, c.router_key,
                *(f for me in c.clients.values() for f in (me.cert, me.key)))
        raise
    return c


def router_certificate(certs: Certificates, name: str, hosts: tuple[str, ...],
                       days: int = 7) -> Identity:
    """A certificate of the CA for host `name`'s router in a multi-host mission (CN = name,
    valid for `hosts`, the addresses its clients and linked routers reach it at). It
    shows it to those that connect to it and to the routers it connects to (mutual TLS
    between routers), so it serves both ends of a link (serverAuth, clientAuth). Files
    `router-NAME-{cert,key}.pem` beside the CA's; on failure neither is left."""
    openssl, san = _openssl_path(), _san(hosts)
    dir = certs.ca_cert.parent
    me = Identity(dir / f"router-{name}-cert.pem", dir / f"router-{name}-key.pem")
    try:
        _issue(openssl, certs, me, name,
               f"subjectAltName={san}\nextendedKeyUsage=serverAuth,clientAuth\n", days)
    except BaseException:
        _remove(me.cert, me.key)
        raise
    return me


def write_private(path: Path, text: str) -> Path:
    """Write a file only its owner can read (mode 0600, also if it existed)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write(text)
    return path


def write_private_config(path: Path, cfg: dict) -> Path:
    """A Zenoh config (JSON, which is JSON5) that holds a password: mode 0600."""
    return write_private(path, json.dumps(cfg, indent=2) + "\n")


# -- helpers --------------------------------------------------------------------------------
def _rule(id: str, messages: list[str], key_exprs: list[str], flows: list[str]) -> dict:
    return {"id": id, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": key_exprs}


def _private_dir(dir: Path) -> Path:
    """The folder, made mode 0700 if it is new (an existing one, e.g. /etc/smc, is left
    as it is: its other files may be read by others)."""
    dir = Path(dir)
    if not dir.is_dir():
        dir.mkdir(parents=True)
        dir.chmod(0o700)
    return dir


def _issue(openssl: str, ca: Certificates, me: Identity, cn: str, extensions: str,
           days: int) -> None:
    """A new key and a certificate for CN=cn signed by the CA, an end entity's (not a CA)
    with `extensions` (subjectAltName, extendedKeyUsage)."""
    csr, ext = me.cert.with_suffix(".csr"), me.cert.with_suffix(".cnf")
    write_private(ext, "basicConstraints=critical,CA:FALSE\n"
                       "keyUsage=critical,digitalSignature\n" + extensions)
    try:
        _openssl(openssl, "req", *EC_KEY, "-keyout", me.key, "-out", csr, "-subj", f"/CN={cn}")
        _openssl(openssl, "x509", "-req", "-in", csr, "-CA", ca.ca_cert, "-CAkey", ca.ca_key,
                 "-set_serial", secrets.randbits(63), "-days", days, "-sha256",
                 "-extfile", ext, "-out", me.cert)
    finally:
        _remove(csr, ext)
    _protect(me.cert, me.key)


def _protect(*files: Path) -> None:
    for f in files:
        f.chmod(0o600)  # in a 0700 folder from the start


def _remove(*files: Path) -> None:
    """Remove what a failed call wrote, as far as it can (the failure is what matters)."""
    for f in files:
        try:
            f.unlink(missing_ok=True)
        except OSError:
            pass


def _openssl_path() -> str:
    openssl = shutil.which("openssl")
    if openssl is None:
        raise RuntimeError("openssl: not found on PATH; it makes the TLS certificates of "
                           "the secure profile")
    return openssl


def _san(hosts: tuple[str, ...]) -> str:
    """A router's subjectAltName: an IP or DNS name per address."""
    if not hosts:
        raise ValueError("hosts: expected at least one router address for the certificate")
    return ",".join(f"{'IP' if _is_ip(h) else 'DNS'}:{h}" for h in hosts)


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
        return True
    except ValueError:
        return False


def _openssl(openssl: str, *args) -> None:
    """Run openssl; its failure as one line (openssl's own message names the file)."""
    argv = [openssl, *map(str, args)]
    done = subprocess.run(argv, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if done.returncode != 0:
        said = " | ".join(line.strip() for line in done.stderr.splitlines() if line.strip())
        raise RuntimeError(f"openssl {args[0]} failed (code {done.returncode}): {said[:400]}")


# -- a deployment's files ---------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    from smc.runtime import zenoh_bus as zb

    p = argparse.ArgumentParser(prog="python -m smc.launch.security",
                                description="certificates, passwords and Zenoh configs of "
                                "a secure deployment (see deploy/zenoh/*-secure.json5)")
    p.add_argument("dir", type=Path, help="output folder, e.g. /etc/smc")
    p.add_argument("--mission", required=True, help="mission name (as SMC_MISSION)")
    p.add_argument("--vehicles", required=True, type=int, help="number of vehicles")
    p.add_argument("--host", action="append", dest="hosts",
                   help="router address for its certificate and the clients (repeatable; "
                   "default 127.0.0.1)")
    p.add_argument("--port", type=int, default=7447)
    p.add_argument("--days", type=int, default=365, help="certificate validity")
    p.add_argument("--autopilot", choices=roles.AUTOPILOTS, default="sim",
                   help="what flies the vehicles: their simulators, or autopilot bridges")
    p.add_argument("--viewer", action="store_true",
                   help="a user for the viewer service too (the live view in Foxglove)")
    args = p.parse_args(argv)
    hosts = tuple(args.hosts or ["127.0.0.1"])
    try:
        profile = make_profile(args.dir, args.mission, args.vehicles, hosts, args.days,
                               args.autopilot, ("viewer",) if args.viewer else ())
        zenoh_dir = _private_dir(profile.dir / "zenoh")
        limits = rate_limits.downsampling(scenarios.Scenario(name=args.mission),
                                          Keys(args.mission), args.vehicles, speed=1.0,
                                          autopilot=args.autopilot)
        write_private_config(zenoh_dir / "router.json5", zb.router_config(
            f"tls/0.0.0.0:{args.port}", **profile.router_extra(), downsampling=limits))
        for user in profile.credentials:
            write_private_config(zenoh_dir / f"{user}.json5", zb.client_config(
                f"tls/{hosts[0]}:{args.port}", **profile.client_extra(user)))
    except (OSError, RuntimeError, ValueError) as e:  # a folder or file in the way, openssl
        print(f"{p.prog}: error: {e}", file=sys.stderr)
        return 2  # bad input (smc.app.errors.USAGE)
    print(f"wrote {profile.dir}/tls/ (CA, router and <user> certificates), "
          f"{profile.passwords.name}, zenoh/router.json5 and zenoh/<user>.json5 for "
          f"{', '.join(profile.credentials)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
