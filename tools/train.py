"""Same as `revqom-train`; see revqom_plugin/opencood/train.py."""

import sys

from revqom_plugin.opencood.train import main

if __name__ == "__main__":
    sys.exit(main())
