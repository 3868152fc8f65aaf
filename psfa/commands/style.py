"""``psfa style CKPT REC -o style.json``: the style code of a recording (or corpus clip) under a model."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from psfa.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("style", help="extract a style code from a whole motion sequence")
    p.add_argument("checkpoint", type=Path, help="checkpoint folder")
    p.add_argument("recording", type=Path,
                   help="recording folder (`psfa track`), a corpus clip .npz, or a corpus folder with --clip")
    p.add_argument("--clip", default=None, help="clip id when RECORDING is a corpus folder")
    p.add_argument("-o", "--out", type=Path, required=True, help="style JSON to write")
    p.set_defaults(func=run)


def load_motion(path: Path, clip_id: str | None):
    """``(displacements (T, N, 3), topology name, subject)`` from a recording, corpus clip or corpus."""
    import numpy as np

    from psfa.tracking.recording import Recording, RecordingError

    if Recording.is_folder(path):
        try:
            rec = Recording.load(path)
        except RecordingError as exc:
            raise UserError(str(exc)) from exc
        return rec.displacements, rec.topology, path.name
    if path.is_dir() and (path / "index.json").is_file():
        from psfa.data.corpus import Corpus, CorpusError

        corpus = Corpus(path)
        if not clip_id:
            raise UserError(f"{path} is a corpus: name a clip with --clip (e.g. {corpus.infos[0].id})")
        try:
            clip = corpus.load(clip_id)
        except CorpusError as exc:
            raise UserError(str(exc)) from exc
        return clip.displacements, corpus.topology, clip.subject
    if path.suffix == ".npz" and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                disp = z["displacements"]
        except (OSError, KeyError, ValueError) as exc:
            raise UserError(f"{path} holds no displacements array: {exc}") from exc
        return disp, None, path.stem
    raise UserError(f"{path} is not a recording folder, corpus or clip .npz")


def run(args: argparse.Namespace) -> int:
    from psfa.files import atomic_write_json
    from psfa.inference.style import extract_style
    from psfa.pipeline import style_document
    from psfa.training.checkpoint import load_checkpoint

    ck = load_checkpoint(args.checkpoint)
    disp, topo, subject = load_motion(args.recording, args.clip)
    if topo is not None:
        ck.check_topology(topo, disp.shape[1])
    else:
        ck.topology.check_vertices(disp, "displacements")
    if ck.model.decomposition.style_encoder is None:
        raise UserError(f"checkpoint {args.checkpoint} ({ck.train_config.name}) has no style encoder")
    code = extract_style(ck.model, disp)
    atomic_write_json(args.out, style_document(code.tolist(), args.checkpoint, subject))
    sys.stdout.write(json.dumps({"style": str(args.out), "frames": int(disp.shape[0]), "dim": int(code.size)}) + "\n")
    return 0
