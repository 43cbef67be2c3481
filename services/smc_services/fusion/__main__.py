"""Entry point: `smc-fusion --scenario FILE --zenoh CONFIG [--id N] [--mission NAME]`
(also `python -m smc_services.fusion`): the fusion service as its own process over Zenoh."""

import sys

from smc.launch import node
from smc_services.fusion import Fusion


def main(argv=None) -> int:
    return node.main(Fusion, argv)


if __name__ == "__main__":
    sys.exit(main())
