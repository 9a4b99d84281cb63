"""CLI subcommands: one module each, providing ``register(subparsers)``; imports stay light."""
