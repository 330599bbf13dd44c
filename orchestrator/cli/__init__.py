"""The `micron` command: one module per verb, sharing the connection flags of flags.py."""
from orchestrator.cli.main import main

__all__ = ["main"]
