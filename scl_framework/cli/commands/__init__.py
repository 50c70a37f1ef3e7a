"""One module per ``scl`` sub-command; each exposes ``register(subparsers)``."""
