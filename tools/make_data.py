"""Same as `revqom-make-data`; see revqom_plugin/sim/cli.py."""

import sys

from revqom_plugin.sim.cli import main

if __name__ == "__main__":
    sys.exit(main())
