"""Subcommands of the rdverify CLI; each module exposes ``register(subparsers)``."""
