"""The errors a user's input raises, in a leaf module that imports nothing of conseq's, so that
any module can raise them without an import cycle (tests/test_imports.py keeps it so)."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration value or file a user supplied is wrong."""
