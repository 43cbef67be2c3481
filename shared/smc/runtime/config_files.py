"""The files a Zenoh config names (TLS certificates and keys, the password dictionary),
checked before Zenoh opens them: a missing or damaged one is named in one line."""

from __future__ import annotations

import base64
import binascii
import re
from collections.abc import Callable
from pathlib import Path

# the files a config may name, and the PEM block each must hold (None: any readable file)
FILES = {
    "transport/link/tls/root_ca_certificate": "CERTIFICATE",
    "transport/link/tls/listen_certificate": "CERTIFICATE",
    "transport/link/tls/listen_private_key": "PRIVATE KEY",
    "transport/link/tls/connect_certificate": "CERTIFICATE",
    "transport/link/tls/connect_private_key": "PRIVATE KEY",
    "transport/auth/usrpwd/dictionary_file": None,
}
_PEM = re.compile(r"-----BEGIN ([A-Z0-9 ]+)-----([A-Za-z0-9+/=\s]*)-----END \1-----")


def check(setting: Callable[[str], object], where) -> None:
    """Each certificate, key and password file a config names (setting(path) its value,
    None if unset) can be read and holds what it should: Zenoh's own errors never name
    the file ("Unable to connect to any of [tls/...]" for a damaged CA certificate).
    ValueError naming the file, the setting and the config otherwise."""
    for path, kind in FILES.items():
        name = setting(path)
        if name is not None:
            problem = _file_problem(Path(name), kind)
            if problem:
                raise ValueError(f"{name}: {problem} (named by {path} in {where})")


def _file_problem(file: Path, kind: str | None) -> str | None:
    """What is wrong with a PEM file of `kind` ("CERTIFICATE", "PRIVATE KEY"), if anything:
    unreadable, no such block, or a block whose DER is cut short or padded."""
    try:
        text = file.read_text(errors="replace")
    except OSError as e:
        return f"cannot read it ({e.strerror})"
    if kind is None:
        return None
    blocks = [b for label, b in _PEM.findall(text) if label.endswith(kind)]
    if not blocks:
        return f"no PEM {kind.lower()} in it (expected a -----BEGIN {kind}----- block)"
    if not all(_whole_der(b) for b in blocks):
        return f"a damaged PEM {kind.lower()} (its contents are cut short or corrupted)"
    return None


def _whole_der(body: str) -> bool:
    """A base64 body that decodes to one whole DER SEQUENCE (its length as declared)."""
    try:
        der = base64.b64decode("".join(body.split()), validate=True)
    except (binascii.Error, ValueError):
        return False
    if len(der) < 2 or der[0] != 0x30:
        return False
    n = der[1]
    if n < 0x80:
        return 2 + n == len(der)
    size = n & 0x7F
    return 2 + size + int.from_bytes(der[2:2 + size], "big") == len(der)
