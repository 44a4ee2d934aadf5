"""Errors a user can fix by changing what they gave: the entry points print the message alone (no
traceback) and exit with status 2. Light on purpose: checks run before the heavy imports."""

from __future__ import annotations


class ConfigError(ValueError):
    """A value (a config option, a file given in one) that cannot work; the message says which and
    what to give instead."""


class MissingFileError(ConfigError, FileNotFoundError):
    """A file named in the config that is not there."""
