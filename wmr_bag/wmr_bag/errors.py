"""Exceptions of the bag package.

``BagError`` is the base; writing failures are also ``OSError`` (disk full, read-only file
system, a bag directory that is not empty), reading failures are also ``ValueError``
(truncated or corrupted files, malformed metadata), and a message type whose definition cannot
be found is a ``LookupError``.
"""

from __future__ import annotations


class BagError(Exception):
    """Base class of every error raised by :mod:`wmr_bag`."""


class BagWriteError(BagError, OSError):
    """A bag could not be created or written; the message names the path and the cause."""


class BagReadError(BagError, ValueError):
    """A bag could not be read (missing, truncated, corrupted or malformed)."""


class MessageDefinitionError(BagError, LookupError):
    """The ``.msg`` definition of a type (or of one of its fields) was not found."""
