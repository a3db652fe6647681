"""``python -m conseq`` runs the command-line tool."""

from conseq.cli import main

main()
