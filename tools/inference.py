"""Same as `revqom-infer`; see revqom_plugin/opencood/inference.py."""

import sys

from revqom_plugin.opencood.inference import main

if __name__ == "__main__":
    sys.exit(main())
