"""``python -m opticap``: the same as the ``opticap`` command."""

from opticap.cli import main

main()
