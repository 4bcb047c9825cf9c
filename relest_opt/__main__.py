"""``python -m relest_opt``: the command line."""

import sys

from relest_opt.cli import main

sys.exit(main())
