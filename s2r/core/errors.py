"""User-facing errors.

Every error a person can fix by changing an input (a file, a field, a flag, a
camera) is raised as :class:`S2RError` (or a subclass) with a message that
names the thing and what was expected. The command line prints these without
a traceback and exits with status 2.
"""

from __future__ import annotations


class S2RError(Exception):
    """An error caused by input the user can fix; the message says how."""


class ConfigError(S2RError):
    """A configuration or data file (rig, recording, mapping) is invalid."""


class SafetyError(S2RError):
    """A robot command was refused because it leaves the safety envelope."""
