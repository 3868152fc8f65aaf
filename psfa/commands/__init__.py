"""CLI sub-commands, one module each, discovered by :mod:`psfa.cli` (``_*`` modules are shared helpers).

:mod:`psfa.cli` imports every command module to build its parser, so a command imports what it runs
inside its handler: at module level the pipeline, tracking, rendering and benchmark modules (scipy
among them) would add about 4 s to every ``psfa`` call, ``psfa --help`` included.
"""
