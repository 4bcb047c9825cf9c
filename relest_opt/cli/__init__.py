"""The ``relest-opt`` command line: one module per command (its options, its example and its
handler together), the shared argument groups in :mod:`~relest_opt.cli.arguments`, what the
handlers share in :mod:`~relest_opt.cli.helpers`, and the program (the parser, the error
mapping, the exit codes, the list of commands) in :mod:`~relest_opt.cli.app`.

Every command prints a plain aligned table, or JSON with ``--json``. Bad input ends with a
one-line ``error: ...`` and exit status 2, never a traceback. ``relest-opt --help`` lists the
commands; ``relest-opt COMMAND -h`` shows one's options, their defaults and an example.
"""

from relest_opt.cli.app import main
from relest_opt.cli.arguments import OUTPUT, STORE

__all__ = ["OUTPUT", "STORE", "main"]
