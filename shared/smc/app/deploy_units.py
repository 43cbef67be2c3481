"""`smc deploy units --prefix PREFIX --out DIR`: the systemd units of a host, written from
the templates in deploy/systemd with their @BIN@, @USER@ and @ENV@ filled in.

The templates are the documentation (each setting commented there); this only puts the
install's paths into them. A path that systemd would read as something else (a space
splits ExecStart=, `%` is a specifier, `$` an environment variable) is refused."""

from __future__ import annotations

import argparse
from pathlib import Path

TEMPLATES = Path(__file__).resolve().parents[3] / "deploy" / "systemd"
VENV_BIN = ".venv/bin"  # PREFIX/.venv/bin: where `make venv` puts the entry points
DEFAULT_USER = "smc"
DEFAULT_ENV = "/etc/smc/smc.env"


def add_arguments(sub) -> None:
    """Add the `units` sub-command to `smc deploy`'s sub-parsers."""
    u = sub.add_parser("units", help="the systemd units of this host, for the install at "
                       "PREFIX (README \"Deploying service by service\")")
    where = u.add_mutually_exclusive_group(required=True)
    where.add_argument("--prefix", help="the checkout the units run from, e.g. /opt/smc "
                       f"(its entry points in PREFIX/{VENV_BIN})")
    where.add_argument("--bin", help="the folder of the entry points (smc-router, ...) "
                       f"instead of PREFIX/{VENV_BIN}")
    u.add_argument("--out", required=True, type=Path,
                   help="folder to write the units to (then copy them to /etc/systemd/system)")
    u.add_argument("--user", default=DEFAULT_USER,
                   help=f"the user the services run as (default {DEFAULT_USER})")
    u.add_argument("--env", default=DEFAULT_ENV,
                   help=f"the environment file of the units (default {DEFAULT_ENV})")
    u.add_argument("--force", action="store_true",
                   help="overwrite a unit in --out that differs from the one written")
    u.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write every template's unit to args.out; nothing is written if one would overwrite a
    different file without --force."""
    from smc.app.errors import UsageError

    bin_dir = _path("--bin", args.bin) if args.bin else \
        _path("--prefix", args.prefix).rstrip("/") + "/" + VENV_BIN
    values = {"@BIN@": bin_dir, "@USER@": _user(args.user), "@ENV@": _path("--env", args.env)}
    templates = sorted(TEMPLATES.glob("*.service"))
    if not templates:
        raise UsageError(f"no unit templates in {TEMPLATES} (smc deploy units runs from a "
                         "checkout of smc-search)")
    units = {t.name: render(t.read_text(), values, t.name) for t in templates}
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: not a folder")
    if folders := [n for n in units if (out / n).is_dir()]:
        raise UsageError(f"--out {out}: {', '.join(folders)}: a folder where a unit goes")
    clash = [n for n, text in units.items() if (out / n).exists()
             and (out / n).read_text() != text]
    if clash and not args.force:
        raise UsageError(f"--out {out}: {', '.join(clash)} exist{'s' if len(clash) == 1 else ''}"
                         " and differ from the units written (--force to overwrite)")
    out.mkdir(parents=True, exist_ok=True)
    for name, text in units.items():
        same = (out / name).is_file() and (out / name).read_text() == text
        if not same:
            (out / name).write_text(text)
        print(f"{'unchanged' if same else 'wrote'} {out / name}")
    print(f"install: cp {out}/*.service /etc/systemd/system/ && systemctl daemon-reload")
    return 0


def render(template: str, values: dict[str, str], name: str = "unit") -> str:
    """The unit of one template: its `#@` lines (about the template) dropped, each marker
    replaced by its value."""
    import re

    from smc.app.errors import UsageError

    lines = [ln for ln in template.splitlines(keepends=True) if not ln.startswith("#@")]
    text = f"# Written by `smc deploy units` from deploy/systemd/{name}.\n" + "".join(lines)
    for marker, value in values.items():
        text = text.replace(marker, value)
    if left := sorted(set(re.findall(r"@[A-Z_]+@", text))):
        raise UsageError(f"deploy/systemd/{name}: a marker without a value: {left}")
    return text


# what systemd reads in a path as itself: no spaces, quotes, `%` specifiers, `$` variables,
# `\` escapes or `;` separators
_PATH_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789/._+-")


def _path(flag: str, value: str) -> str:
    """An absolute, normalised path made of the characters systemd takes literally; without
    its trailing slash."""
    from smc.app.errors import UsageError

    odd = sorted(set(value) - _PATH_CHARS)
    if not value.startswith("/"):
        raise UsageError(f"{flag} {value!r}: expected an absolute path (e.g. /opt/smc)")
    if odd:
        raise UsageError(f"{flag} {value!r}: expected only letters, digits and / . _ + - "
                         f"(not {''.join(odd)!r}: systemd would not read it as a path)")
    parts = value.rstrip("/").split("/")[1:]
    if any(p in ("", ".", "..") for p in parts):
        raise UsageError(f"{flag} {value!r}: expected a normalised path (no //, . or ..)")
    return "/" + "/".join(parts)


def _user(value: str) -> str:
    from smc.app.errors import UsageError

    ok = value[:1].isalpha() or value[:1] == "_"
    if not ok or set(value) - _PATH_CHARS or "/" in value or "+" in value or len(value) > 31:
        raise UsageError(f"--user {value!r}: expected a user name (letters, digits, _ . -, "
                         "at most 31, beginning with a letter or _)")
    return value
