"""Same as `revqom-codebook`; see revqom_plugin/deploy/codebook_cli.py.

    python tools/revqom_codebook.py export net_epoch10.pth -o codebooks.safetensors --tables ema
    python tools/revqom_codebook.py inspect codebooks.safetensors
    python tools/revqom_codebook.py diff old.safetensors new.safetensors
"""

import sys

from revqom_plugin.deploy.codebook_cli import main

if __name__ == "__main__":
    sys.exit(main())
