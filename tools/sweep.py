"""Same as `revqom-sweep`; see revqom_plugin/opencood/sweep.py."""

import sys

from revqom_plugin.opencood.sweep import main

if __name__ == "__main__":
    sys.exit(main())
