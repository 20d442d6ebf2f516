"""``python -m cddopt`` — the same as the ``cddopt`` console script."""

from cddopt.cli import main

main()
