"""Subcommand groups of the ``featbench`` console script."""
