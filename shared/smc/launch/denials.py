"""What the router denies, in its log: Zenoh's access-control decisions, filtered down to
the denials and capped, and counted back (`denials`) for the run's summary.

Zenoh 1.10.2 logs an access-control decision only at TRACE (target
zenoh::net::routing::interceptor::access_control), one line for every message, allowed
or not, and its Python wheel keeps no drop counts (built without "stats"). Measured here:
a 40 s mission at x20 wrote 2.3 MB of such lines (none a denial); a flood of denied puts
at ~1.2M msg/s, 290 MB in 3 s. So the router's output goes through DENIAL_FILTER (awk,
not Python: ~700k lines/s), which keeps only the denials, each (who, what, key) the 1st
to 3rd, 10th, 100th, ... time and its total when the router exits, and passes the rest
of the log through as it was.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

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
