"""Same as `revqom-compare`; see revqom_plugin/experiments/compare.py."""

import sys

from revqom_plugin.experiments.compare import main

if __name__ == "__main__":
    sys.exit(main())
