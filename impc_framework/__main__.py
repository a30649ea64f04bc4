"""``python -m impc_framework`` runs the ``impc`` command."""

from impc_framework.cli import main

main()
