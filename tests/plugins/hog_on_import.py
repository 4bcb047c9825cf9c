"""A module whose import allocates 64 GiB (tests/test_sweep.py): the check that imports it
runs under the definition's memory limit, so the import fails instead of the machine."""

from forks import LeavesChildren  # noqa: F401

HOARD = bytearray(64 * 2**30)
