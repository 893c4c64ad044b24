"""Same as `revqom-loopback`; see revqom_plugin/deploy/loopback_demo.py."""

import sys

from revqom_plugin.deploy.loopback_demo import main

if __name__ == "__main__":
    sys.exit(main())
