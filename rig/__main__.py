"""``python -m rig``: the same command line as the ``rig`` console script."""

from rig.cli import main

main()
