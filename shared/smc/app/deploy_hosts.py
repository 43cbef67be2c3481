"""`smc deploy config --hosts FILE --out DIR [--secure] [--root PATH]`: each host's Zenoh
configs from a hosts file (smc.launch.hosts): DIR/<host>/router.json5, client.json5 (with
--secure: a <user>.json5 per process, tls/ and passwords, DIR/secure/ the mission's CA),
services.txt. A bad hosts file, or a folder holding an earlier output without --force, is
one line and exit 2, nothing written."""

from __future__ import annotations

import shutil
from pathlib import Path

from smc.app.errors import OK, UsageError
from smc.launch.host_configs import write_host_configs
from smc.launch.host_security import make_hosts_profile
from smc.launch.hosts import HostsError, load_hosts

SECURE = "secure"  # DIR/secure: the mission's CA and every certificate (keep it off the hosts)


def add_arguments(sub) -> None:
    """Add the `config` sub-command to `smc deploy`'s sub-parsers."""
    p = sub.add_parser("config", help="each host's Zenoh configs (its router, its services' "
                       "clients) from a hosts file")
    p.add_argument("--hosts", required=True, help="hosts file (TOML, deploy/hosts.example.toml)")
    p.add_argument("--out", required=True, type=Path, help="output folder: one per host")
    p.add_argument("--secure", action="store_true",
                   help="mutual TLS on every link (routers' too), a user and password per "
                   "service, access control on every router (openssl makes the certificates)")
    p.add_argument("--root", type=Path, default=None,
                   help="where each host's folder goes on the host (e.g. /etc/smc): the "
                   "configs name their files there (default: where they are written)")
    p.add_argument("--days", type=int, default=365, help="--secure: certificate validity")
    p.add_argument("--force", action="store_true",
                   help="replace what an earlier `smc deploy config` wrote in OUT")
    p.set_defaults(func=run)


def run(args) -> int:
    try:
        hosts = load_hosts(args.hosts)
    except HostsError as e:
        raise UsageError(str(e)) from None
    if args.root is not None and not args.root.is_absolute():
        raise UsageError(f"--root {args.root}: expected an absolute path, e.g. /etc/smc")
    if args.days < 1:
        raise UsageError(f"--days {args.days}: expected at least 1")
    if args.secure and (fleet := [h.name for h in hosts.hosts if h.fleet]):
        raise UsageError(f"--secure: host {fleet[0]} is a fleet host (fleet = true), which "
                         "the secure profile does not cover (a user per vehicle process)")
    out = _prepare(args.out, [*hosts.names, SECURE], args.force)
    try:
        profile = make_hosts_profile(hosts, out / SECURE, args.days) if args.secure else None
        folders = write_host_configs(hosts, out, profile, args.root)
    except (OSError, RuntimeError) as e:  # a file in the way, openssl
        raise UsageError(f"--out {out}: {e}") from None
    said = ", ".join(f"{name}/" for name in folders)
    print(f"wrote {out}/: {said}" + (f" and {SECURE}/ (the CA: keep {SECURE}/tls/ca-key.pem "
                                     "off every host)" if profile else ""))
    return OK


def _prepare(out: Path, names: list[str], force: bool) -> Path:
    """`out`, made if missing; what an earlier run wrote there (a host's folder, secure/)
    refused unless `force`, which removes it first."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: is a file, expected a folder")
    found = [n for n in names if (out / n).exists()]
    if found and not force:
        raise UsageError(f"--out {out}: holds an earlier output ({', '.join(found)}); give "
                         "another folder, or --force to replace it")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name in found:
            shutil.rmtree(out / name)
    except OSError as e:
        raise UsageError(f"--out {out}: {e.strerror or e}") from None
    return out.resolve()
