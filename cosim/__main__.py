"""`python -m cosim`: the same as the `hfv-cosim` console script."""

import sys

from .cli import main

sys.exit(main())
