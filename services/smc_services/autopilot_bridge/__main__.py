"""Entry point: `smc-autopilot-bridge --scenario FILE --zenoh CONFIG --id N --mavlink URL
[--mission NAME]` (also `python -m smc_services.autopilot_bridge`): one vehicle's bridge
to its autopilot as its own process over Zenoh."""

import sys

from smc.launch import node
from smc_services.autopilot_bridge import AutopilotBridge


def main(argv=None) -> int:
    return node.main(AutopilotBridge, argv)


if __name__ == "__main__":
    sys.exit(main())
