"""A module whose import starts a daemon (a child in a session of its own, and its child)
that holds the importer's stdout and stderr (tests/test_sweep.py): a check that imports it
must neither wait for the daemon nor leave it running."""

import forks
from forks import LeavesChildren  # noqa: F401 - the solver the definition names

forks.daemon()
