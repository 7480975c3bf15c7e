"""LTODO core library: the algorithms, with no transport, no protobuf and no simulator imports.

Services in ``services/`` translate messages to and from the typed values used here.
"""

__version__ = "0.1.0"
