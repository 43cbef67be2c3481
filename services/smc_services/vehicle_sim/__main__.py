"""Entry point: `smc-vehicle-sim --scenario FILE --zenoh CONFIG [--id N] [--mission NAME]`."""

import sys

from smc.runtime.node import main as _main


def main(argv=None) -> int:
    return _main("vehicle-sim", argv)


if __name__ == "__main__":
    sys.exit(main())
