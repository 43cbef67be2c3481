"""The secure profile of a mission over Zenoh: mutual TLS links, a certificate, user and
password per service, and access control on the router so that every key the services
publish has one writer (only the coordinator commands vehicles, only vehicle-sim i states
vehicle i); what the router denies is logged, capped, and counted (`denials`).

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
import re
import secrets
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from smc import scenario as scenarios
from smc.runtime import rate_limits, roles
from smc.runtime.bus import Keys

MEET = ["declare_subscriber", "declare_queryable", "query", "declare_liveliness_subscriber",
        "liveliness_query"]  # every service may listen and ask, in both directions
DELIVER = ["put", "delete", "reply", "liveliness_token"]  # every service may receive
EC_KEY = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]  # P-256


def service_users(n_vehicles: int) -> list[str]:
    """The Zenoh user of every process of a mission: its process name (smc.runtime.roles)."""
    return [roles.process_name(r, i) for r, i in roles.processes(n_vehicles)]


def writes(keys: Keys, role: str, ident: int = 0) -> dict[str, list[str]]:
    """What a process may send the router, by message kind: its own keys, nothing else."""
    put = roles.role(role).publishes(keys, ident)
    if role == "station":  # announces the start, answers late joiners' queries for it
        return {"put": put, "reply": [keys.start()]}
    return {k: v for k, v in {"put": put, "liveliness_token": [keys.alive(role, ident)]}.items()
            if v}


def access_control(mission: str, n_vehicles: int) -> dict:
    """The router's `access_control` block for one mission of n_vehicles (module doc)."""
    keys = Keys(mission)
    rules = [
        _rule("meet", MEET, ["**"], ["ingress", "egress"]),
        _rule("deliver", DELIVER, ["**"], ["egress"]),
    ]
    users = service_users(n_vehicles)
    # a subject per service: its user name AND its certificate's CN (Zenoh ANDs the
    # properties of a subject), so a password without the key, or the reverse, is no one
    subjects = [{"id": u, "usernames": [u], "cert_common_names": [u]} for u in users]
    policies = [{"id": "services", "rules": ["meet", "deliver"], "subjects": users}]
    for role, ident in roles.processes(n_vehicles):
        user, ids = roles.process_name(role, ident), []
        for kind, key_exprs in writes(keys, role, ident).items():
            messages = ["put", "delete"] if kind == "put" else [kind]
            ids.append(f"{user}/{kind}")
            rules.append(_rule(ids[-1], messages, key_exprs, ["ingress"]))
        policies.append({"id": user, "rules": ids, "subjects": [user]})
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

    def router_extra(self) -> dict:
        return {
            "transport": {
                "link": {"tls": {"listen_certificate": str(self.certs.router_cert),
                                 "listen_private_key": str(self.certs.router_key),
                                 "root_ca_certificate": str(self.certs.ca_cert),
                                 "enable_mtls": True}},  # a client must show a cert of the CA
                "auth": {"usrpwd": {"dictionary_file": str(self.passwords)}},
            },
            "access_control": access_control(self.mission, self.n_vehicles),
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
                 days: int = 7) -> Profile:
    """CA, router certificate for `hosts`, a certificate and a random password per
    service, the router's password file: everything a secure mission needs, under dir.
    If any of it fails, what this call wrote is removed (a half profile, or a CA key
    left behind, is worse than none) and the error says what failed."""
    Keys(mission)  # a clear error for a bad mission name
    dir = Path(dir).resolve()  # configs name files by absolute path
    new = not dir.exists()
    users = service_users(n_vehicles)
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
    return Profile(dir, mission, n_vehicles, certs, passwords, credentials)


def make_certificates(dir: Path, hosts: tuple[str, ...] = ("127.0.0.1", "localhost"),
                      days: int = 7, users: list[str] | tuple[str, ...] = ()) -> Certificates:
    """A CA, a router certificate it signs, valid for `hosts` (IP or DNS subjectAltNames;
    Zenoh's TLS client checks the address it connects to against them), and a client
    certificate per user (CN = the user: the router's access control checks it beside
    the password). Every file 0600; on failure none of the files it names is left."""
    openssl = shutil.which("openssl")
    if openssl is None:
        raise RuntimeError("openssl: not found on PATH; it makes the TLS certificates of "
                           "the secure profile")
    if not hosts:
        raise ValueError("hosts: expected at least one router address for the certificate")
    dir = _private_dir(dir)
    c = Certificates(dir / "ca-cert.pem", dir / "ca-key.pem", dir / "router-cert.pem",
                     dir / "router-key.pem",
                     {u: Identity(dir / f"{u}-cert.pem", dir / f"{u}-key.pem") for u in users})
    san = ",".join(f"{'IP' if _is_ip(h) else 'DNS'}:{h}" for h in hosts)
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


# -- denied access, in the router's log --------------------------------------------------------
# Zenoh 1.10.2 logs an access-control decision only at TRACE (target
# zenoh::net::routing::interceptor::access_control), one line for every message, allowed
# or not, and its Python wheel keeps no drop counts (built without "stats"). Measured here:
# a 40 s mission at x20 wrote 2.3 MB of such lines (none a denial); a flood of denied puts
# at ~1.2M msg/s, 290 MB in 3 s. So the router's output goes through DENIAL_FILTER (awk,
# not Python: ~700k lines/s), which keeps only the denials, each (who, what, key) the 1st
# to 3rd, 10th, 100th, ... time and its total when the router exits, and passes the rest
# of the log through as it was.
ROUTER_LOG = ("error,zenoh::net::routing::interceptor::access_control=trace,"
              "zenoh_link_tls=warn,zenoh_transport::unicast::establishment::accept=debug")


@contextmanager
def denials_logged(enabled: bool) -> Iterator[str]:
    """In the block, when `enabled` (the router's config turns access control on), this
    process's stdout and stderr pass through DENIAL_FILTER on their way to the log; yields
    the Zenoh log filter to open the router's session with (zenoh_bus.open_session's
    `log`). On leaving, the filter has written its totals (it also does if the router is
    killed: it ends when the log's pipe closes, and ignores SIGTERM and SIGINT)."""
    awk = shutil.which("awk") if enabled else None
    if awk is None:
        if enabled:
            print("denied access is not logged: no awk on PATH", file=sys.stderr)
        yield "error"
        return
    sys.stdout.flush()
    sys.stderr.flush()
    log = os.dup(1), os.dup(2)
    flt = subprocess.Popen([awk, DENIAL_FILTER], stdin=subprocess.PIPE, stdout=log[0],
                           stderr=log[1], preexec_fn=_ignore_stop_signals)
    os.dup2(flt.stdin.fileno(), 1)
    os.dup2(flt.stdin.fileno(), 2)
    flt.stdin.close()
    try:
        yield ROUTER_LOG
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, saved in ((1, log[0]), (2, log[1])):
            os.dup2(saved, fd)  # the pipe's last writer gone: the filter ends
            os.close(saved)
        try:
            flt.wait(timeout=10)
        except subprocess.TimeoutExpired:
            flt.kill()
            flt.wait()


def denials(router_log: Path) -> dict[str, int]:
    """What the router denied, from its log: how many times each "WHO: WHAT on KEY" was
    refused. WHO is the service's user (its Zenoh id for a session whose user and
    certificate are no service's), WHAT Zenoh's name of the message and its direction
    ("Put (ingress)", "Declare/Undeclare Liveliness Token (ingress)", ...), KEY the key
    expression. Besides: "ZID: session (a user and certificate of no service)", 1 per such
    session (everything it sends is denied, uncounted when sent without a declared key);
    "tls: REASON" per TLS connection refused (no client certificate, one of another CA);
    "usrpwd: Invalid password." / "usrpwd: Invalid user." per login refused. Exact once the
    router has exited (the filter's totals); while it runs, a lower bound (>= a tenth).
    {} when the log has no denial (or there is no log)."""
    try:
        text = Path(router_log).read_text(errors="replace")
    except FileNotFoundError:
        return {}
    counts: dict[str, int] = {}
    for m in _DENIED.finditer(text):
        counts[m[1]] = max(counts.get(m[1], 0), int(m[2]))
    return counts


# -- helpers --------------------------------------------------------------------------------
_DENIED = re.compile(r" smc-acl denied (.+) \(#(\d+)(?:, at exit)?\)$", re.MULTILINE)

# The router's output in, the same out but for Zenoh's access-control and login decisions
# (zenoh 1.10.2's wording): of those only the denials, as ` smc-acl denied WHO: WHAT (#N)`.
# A decision "cached" when a key is declared (9 in a row, one per message kind, after the
# "caching permissions" line) is no message's and is skipped; every service is one subject,
# so a message's decision is one line.
DENIAL_FILTER = r"""
BEGIN {
    FIRST = 3; MAXKEYS = 500; LOGIN = "UsrPwd extension - Recv OpenSyn. "
    K = "Query|Reply|Put|Delete|Declare/Undeclare Subscriber|Declare/Undeclare Queryable"
    K = K "|Declare/Undeclare Liveliness Token|Liveliness Query|Declare Liveliness Subscriber"
    split(K, KIND, "|")
}
(p = index($0, "interceptor::access_control")) { acl(message(p)); next }
(p = index($0, "zenoh_link_tls::")) && substr($0, 1, p) ~ /WARN/ { tls(message(p)); next }
(p = index($0, "establishment::accept")) && substr($0, 1, p) ~ /DEBUG/ { login(message(p)); next }
{ print; fflush() }
function message(p,   s) { s = substr($0, p); return substr(s, index(s, " ") + 1) }
function thread() { return match($0, /ThreadId\([0-9]+\)/) ? substr($0, RSTART, RLENGTH) : "" }
function who(zid) { return (zid in USER) ? USER[zid] : zid }
function acl(msg,   q, k, t, zid, rest, denied) {
    if (index(msg, "Using cached result: ") == 1) {
        if ((q = index(msg, " is unauthorized to ")))
            deny(who(substr(msg, 22, q - 22)), substr(msg, q + 20))
        return
    }
    t = thread()
    if (index(msg, "ACL (") == 1 && (k = index(msg, "): caching permissions for `"))) {
        ckey[t] = substr(msg, k + 28); sub(/`[^`]*$/, "", ckey[t])
        cdir[t] = substr(msg, 6, k - 6); ci[t] = 1
        return
    }
    if ((q = index(msg, " is unauthorized to ")) || (q = index(msg, " is authorized to "))) {
        denied = substr(msg, q + 4, 1) == "u"; rest = substr(msg, q + (denied ? 20 : 18))
        zid = msg; sub(/ .*/, "", zid)
        if (match(msg, /Username\([^)]*\)/)) USER[zid] = substr(msg, RSTART + 9, RLENGTH - 10)
        if (ci[t] && rest == KIND[ci[t]] " (" cdir[t] ") on " ckey[t]) {
            ci[t] = ci[t] < 9 ? ci[t] + 1 : 0
            return
        }
        ci[t] = 0
        if (denied) deny(who(zid), rest)
        return
    }
    if ((q = index(msg, " did not match any configured ACL subject"))) {
        deny(substr(msg, 1, q - 1), "session (a user and certificate of no service)")
        return
    }
    print; fflush()
}
function tls(msg) {
    if (index(msg, "tls handshake eof")) return
    if (sub(/\. Hint: increase the system open file limit\.$/, "", msg)) deny("tls", msg)
    else { print; fflush() }
}
function login(msg) {
    if (index(msg, LOGIN) != 1) return
    msg = substr(msg, length(LOGIN) + 1); sub(/ at \/.*$/, "", msg); deny("usrpwd", msg)
}
function deny(name, what,   id, c, r) {
    last = $1; id = name ": " what
    if (!(id in count) && ++ids > MAXKEYS) {
        r = index(what, ") on ")
        id = "(others): " (r ? substr(what, 1, r) " on (other keys)" : what)
    }
    c = ++count[id]
    if (c <= FIRST || c ~ /^10+$/) { say(id, c, ""); shown[id] = c }
}
function say(id, c, note,   stamp) {
    stamp = last; gsub(/\033\[[0-9;]*m/, "", stamp)
    print stamp " smc-acl denied " id " (#" c note ")"; fflush()
}
END { for (id in count) if (shown[id] != count[id]) say(id, count[id], ", at exit") }
"""


def _ignore_stop_signals() -> None:
    """In the filter's process: it ends when the log's pipe closes, not before (a SIGTERM
    to the whole group, as systemd sends, would lose what is still in the pipe)."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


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
    args = p.parse_args(argv)
    hosts = tuple(args.hosts or ["127.0.0.1"])
    try:
        profile = make_profile(args.dir, args.mission, args.vehicles, hosts, args.days)
        zenoh_dir = _private_dir(profile.dir / "zenoh")
        limits = rate_limits.downsampling(scenarios.Scenario(name=args.mission),
                                          Keys(args.mission), args.vehicles, speed=1.0)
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
