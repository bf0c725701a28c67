"""``python -m ftbsysid.cli``: the console script."""

from ftbsysid.cli import main

main()
