"""``python -m relest_opt``: the command line."""

import sys

from relest_opt.cli import main

if __name__ == "__main__":
    sys.exit(main())
