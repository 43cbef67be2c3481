"""Entry point: `smc-vehicle-sim --scenario FILE --zenoh CONFIG [--id N] [--mission NAME]`
(also `python -m smc_services.vehicle_sim`):
the vehicle-sim service as its own process over Zenoh."""

import sys

from smc.launch import node
from smc_services.vehicle_sim import VehicleSim


def main(argv=None) -> int:
    return node.main(VehicleSim, argv)


if __name__ == "__main__":
    sys.exit(main())
