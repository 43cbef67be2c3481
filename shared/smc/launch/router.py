"""A Zenoh router as a plain Python process (no zenohd binary exists for these machines):
`python -m smc.launch.router --config ROUTER.json5` or `--listen tcp/127.0.0.1:7447`.
With access control in its config, what it denies is in its log (smc.launch.denials)."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from smc.launch import denials
from smc.runtime import zenoh_bus as zb


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="smc-router", description=__doc__.split("\n")[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--config", help="router config (JSON5)")
    g.add_argument("--listen", help="endpoint to listen on, e.g. tcp/127.0.0.1:7447")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s router %(levelname)s %(message)s")
    log = logging.getLogger("smc.router")
    try:
        cfg = zb.load_config(args.config) if args.config else zb.router_config(args.listen)
    except (FileNotFoundError, ValueError) as e:  # the config, or a file it names
        log.error("%s", e)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with denials.denials_logged(bool(zb.setting(cfg, "access_control/enabled"))) as zlog:
        try:
            session = zb.open_session(cfg, log=zlog)
        except Exception as e:
            log.error("cannot start the router: %s", e)
            return 3
        with session:
            log.info("router %s up", session.zid())
            while not stop.wait(0.2):
                pass
        log.info("router stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
