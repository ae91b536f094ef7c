"""The one error of the bag modules."""

from __future__ import annotations


class BagError(RuntimeError):
    """A bag cannot be written, read or repaired; the message says which file and what to do."""
