"""`python -m qrkit_cli`: the `qrkit` command (what the reproducible mode restarts itself as)."""

from .main import main

main()
