"""Entry point: `smc-coordinator --scenario FILE --zenoh CONFIG [--id N] [--mission NAME]`."""

import sys

from smc.runtime.node import main as _main


def main(argv=None) -> int:
    return _main("coordinator", argv)


if __name__ == "__main__":
    sys.exit(main())
