"""Entry point: `smc-viewer --scenario FILE --zenoh CONFIG [--mission NAME] [--port PORT]
[--host HOST]` (also `python -m smc_services.viewer`): the Foxglove live view of a mission."""

import sys

from smc.launch import node
from smc_services.viewer import Viewer


def main(argv=None) -> int:
    return node.main(Viewer, argv)


if __name__ == "__main__":
    sys.exit(main())
