"""Forced alignment finds the /p b m/ of a generated sentence near the generator's own timings."""

from __future__ import annotations

import pytest

pytest.importorskip("pocketsphinx")


def test_alignment_finds_bilabials(tmp_path):
    from psfa.audio.alignment import align_phones, bilabial_segments
    from psfa.data.synth import Subject, render_sentence

    r = render_sentence("Bring me the blue paper from the big brown box.", Subject(id="S01"), seed=0)
    found = bilabial_segments(align_phones(r.audio, r.text))
    truth = [(p, a) for p, a, _ in r.phonemes if p in ("p", "b", "m")]
    assert len(found) >= len(truth) - 2
    # every aligned bilabial lies within 80 ms of one of the generator's bilabials
    for seg in found:
        assert min(abs(seg.start - a) for _, a in truth) < 0.08
    assert seg.frames(25.0)[1] > seg.frames(25.0)[0]


def test_the_aligner_process_gives_the_same_phones_and_leaves_the_callers_threads_running():
    """pocketsphinx holds the GIL while it decodes: the API's fast path aligns in a child process so that
    its event loop keeps serving. Same phones as in process; a thread that wakes every 5 ms meanwhile is
    never held up for long (in process it waits out the whole decode: ~0.9 s for 4 s of speech here)."""
    import threading
    import time

    import numpy as np

    from psfa.audio.alignment import AlignerProcess, align_phones
    from psfa.data.synth import Subject, render_sentence

    text = "Bring me the blue paper from the big brown box, then put the map back by the lamp."
    audio = np.tile(render_sentence(text, Subject(id="S02"), seed=1).audio, 2)
    aligner = AlignerProcess()
    try:
        aligner.warm()
        gaps: list[float] = []
        done = threading.Event()

        def tick() -> None:
            last = time.perf_counter()
            while not done.is_set():
                time.sleep(0.005)
                now = time.perf_counter()
                gaps.append(now - last)
                last = now

        ticker = threading.Thread(target=tick)
        ticker.start()
        try:
            phones = aligner(audio, text + " " + text)
        finally:
            done.set()
            ticker.join()
    finally:
        aligner.close()
    assert phones == align_phones(audio, text + " " + text) and len(phones) > 40
    assert max(gaps) < 0.3, f"the caller's thread stalled {max(gaps):.2f} s"


def test_the_aligner_process_survives_its_child_dying():
    """A child that died (killed, out of memory) fails the call in flight with a clear error at most,
    and the next call starts a new one."""
    from psfa.audio.alignment import AlignerProcess, align_phones
    from psfa.data.synth import Subject, render_sentence

    r = render_sentence("Bring me the blue paper.", Subject(id="S01"), seed=0)
    aligner = AlignerProcess()
    try:
        first = aligner(r.audio, r.text)
        child = aligner._child()
        child.kill()
        child.wait(10)
        assert aligner(r.audio, r.text) == first == align_phones(r.audio, r.text)
        assert aligner._child().pid != child.pid
    finally:
        aligner.close()
    assert child.returncode is not None
