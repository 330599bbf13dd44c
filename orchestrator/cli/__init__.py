"""The `micron` command: one module per verb, sharing the connection flags of flags.py."""
from orchestrator.cli.app import main

__all__ = ["main"]
