"""Entry point: `smc-recorder --scenario FILE --zenoh CONFIG [--id N] [--mission NAME]`
(also `python -m smc_services.recorder`): the recorder service as its own process over Zenoh."""

import sys

from smc.launch import node
from smc_services.recorder import Recorder


def main(argv=None) -> int:
    return node.main(Recorder, argv)


if __name__ == "__main__":
    sys.exit(main())
