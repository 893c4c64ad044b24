"""Same as `revqom-compare`; see revqom_plugin/opencood/compare.py."""

import sys

from revqom_plugin.opencood.compare import main

if __name__ == "__main__":
    sys.exit(main())
