"""Subcommands of the `photopose` CLI, one module each, discovered by photopose.cli."""
