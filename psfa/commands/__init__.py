"""CLI sub-commands, one module each, discovered by :mod:`psfa.cli`."""
