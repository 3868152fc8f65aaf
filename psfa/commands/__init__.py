"""CLI sub-commands, one module each, discovered by :mod:`psfa.cli` (``_*`` modules are shared helpers).

:mod:`psfa.cli` imports every command module to build its parser, so a command imports what it runs
inside its handler: at module level they would load torch, PyAV, mediapipe and scipy for ``psfa --help``.
"""
