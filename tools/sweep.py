"""Same as `revqom-sweep`; see revqom_plugin/experiments/sweep.py."""

import sys

from revqom_plugin.experiments.sweep import main

if __name__ == "__main__":
    sys.exit(main())
