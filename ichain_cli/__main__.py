"""`python -m ichain_cli`: the ichain command line, as the `ichain` script."""

from ichain_cli.cli import main

main()
