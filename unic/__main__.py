"""``python -m unic`` runs the ``unic`` command."""

from unic.cli import main

main()
