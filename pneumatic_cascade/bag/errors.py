"""Exceptions of the bag subpackage."""


class BagError(Exception):
    """A bag cannot be written or read (not an MCAP file, unknown topic, bad argument...)."""
