"""Same as `revqom-bench-entropy`; see revqom_plugin/experiments/benchmark_entropy.py."""

import sys

from revqom_plugin.experiments.benchmark_entropy import main

if __name__ == "__main__":
    sys.exit(main())
