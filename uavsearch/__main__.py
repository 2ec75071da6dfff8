"""``python -m uavsearch`` = the ``uavsearch`` console script."""

from uavsearch.cli import main

main()
