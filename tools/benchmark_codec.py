"""Same as `revqom-bench-codec`; see revqom_plugin/experiments/benchmark_codec.py."""

import sys

from revqom_plugin.experiments.benchmark_codec import main

if __name__ == "__main__":
    sys.exit(main())
