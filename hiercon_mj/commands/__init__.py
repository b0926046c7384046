"""Subcommands of the ``hiercon`` CLI; each module exposes ``register(subparsers)``."""
