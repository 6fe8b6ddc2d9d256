"""Typed errors of swarm-service.

Every error subclasses both :class:`SwarmError` and the closest built-in, so a caller may
catch either.  Only the CLI turns them into exit codes and one-line messages.
"""

from __future__ import annotations


class SwarmError(Exception):
    """Base of every error raised on purpose by swarm-service."""


class DimensionError(SwarmError, ValueError):
    """A matrix or vector has the wrong shape."""


class ConfigError(SwarmError, ValueError):
    """A configuration file, key or value is invalid; the message names it."""


class NotExcitingError(SwarmError, ValueError):
    """Learning data does not satisfy the rank (persistent excitation) condition."""


class NotStabilisingError(SwarmError, ValueError):
    """A gain does not stabilise the (nominal) closed loop."""
