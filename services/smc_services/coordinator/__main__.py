"""Entry point: `smc-coordinator --scenario FILE --zenoh CONFIG [--id N] [--mission NAME]`
(also `python -m smc_services.coordinator`):
the coordinator service as its own process over Zenoh."""

import sys

from smc.launch import node
from smc_services.coordinator import Coordinator


def main(argv=None) -> int:
    return node.main(Coordinator, argv)


if __name__ == "__main__":
    sys.exit(main())
