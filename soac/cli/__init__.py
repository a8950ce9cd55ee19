"""The ``soac`` command line."""
