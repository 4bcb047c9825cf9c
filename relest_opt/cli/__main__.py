"""``python -m relest_opt.cli``: the command line."""

import sys

from relest_opt.cli.app import main

if __name__ == "__main__":
    sys.exit(main())
