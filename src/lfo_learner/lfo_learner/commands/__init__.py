"""Subcommands of the ``lfo`` command line; each module has ``register(subparsers)``."""
