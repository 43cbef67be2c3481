"""Entry point: `smc-atr-sensor --scenario FILE --zenoh CONFIG [--id N] [--mission NAME]`
(also `python -m smc_services.atr_sensor`): the atr-sensor service as its own process over Zenoh."""

import sys

from smc.launch import node
from smc_services.atr_sensor import AtrSensor


def main(argv=None) -> int:
    return node.main(AtrSensor, argv)


if __name__ == "__main__":
    sys.exit(main())
