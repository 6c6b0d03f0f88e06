"""Subcommands of the ``tactinsert`` command line, one module each."""
