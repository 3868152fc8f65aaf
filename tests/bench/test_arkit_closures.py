"""The figures of psfa/bench/arkit_closures.py on hand-made weights: the rise test passes where the closing
weights rise on the /p b m/ frames, and the means separate those frames from the others."""

from __future__ import annotations

import numpy as np

from psfa.bench.arkit_closures import weight_figures
from psfa.export.arkit.names import INDEX, NUM_SHAPES


def test_a_closure_in_mouth_close_rises_and_one_in_the_jaw_does_not() -> None:
    spans = [(10, 13), (30, 33), (50, 53)]
    seal = np.zeros((80, NUM_SHAPES))
    seal[:, INDEX["jawOpen"]] = 0.3
    for a, b in spans:  # lips sealed with the jaw open: mouthClose carries the closure
        seal[a:b, INDEX["mouthClose"]] = 0.3
    f = weight_figures(seal, spans)
    assert f["rise_rate"] == 1.0 and f["mean"]["mouthClose"] == {"pbm": 0.3, "elsewhere": 0.0}
    jaw = np.zeros((80, NUM_SHAPES))
    jaw[:, INDEX["jawOpen"]] = 0.3
    for a, b in spans:  # the jaw shuts instead: the same closed mouth, no rise of mouthClose / mouthPress
        jaw[a:b, INDEX["jawOpen"]] = 0.0
    g = weight_figures(jaw, spans)
    assert g["rise_rate"] == 0.0 and g["mean"]["jawOpen"] == {"pbm": 0.0, "elsewhere": 0.3}
