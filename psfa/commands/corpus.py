"""``psfa corpus synth|add|vocaset|info``: make the synthetic corpus, track videos into a corpus,
convert VOCASET, describe a corpus folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from psfa.errors import UserError
from psfa.progress import progress_bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("corpus", help="synthetic corpus and corpus folders")
    csub = p.add_subparsers(dest="corpus_command", metavar="ACTION")
    s = csub.add_parser("synth", help="synthesize a multi-subject corpus (espeak-ng or Flite speech + procedural motion)")
    s.add_argument("--subjects", type=int, default=12, help="number of subjects (default 12)")
    s.add_argument("--sentences", type=int, default=40, help="sentences per subject (default 40)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--engine", choices=("espeak", "mixed", "flite"), default="espeak",
                   help="speech engine: espeak-ng (default), Flite for every second subject (mixed), or Flite")
    s.add_argument("--out", type=Path, required=True, help="new folder to write")
    s.set_defaults(func=run_synth)
    v = csub.add_parser("vocaset", help="convert a VOCASET folder (release layout) into a corpus")
    v.add_argument("src", type=Path)
    v.add_argument("--out", type=Path, required=True)
    v.add_argument("--transcripts", type=Path, help="TSV: subject, sequence, text (enables pairing)")
    v.add_argument("--same-name-same-sentence", action="store_true",
                   help="treat equal sequence names as the same sentence (pairing without transcripts)")
    v.set_defaults(func=run_vocaset)
    a = csub.add_parser("add", help="track talking videos into an auxiliary corpus (with ASR transcripts)")
    a.add_argument("dir", type=Path, help="corpus folder (created if missing)")
    a.add_argument("videos", type=Path, nargs="+")
    a.add_argument("--subject", help="one subject id for all videos (default: each video's file stem)")
    a.add_argument("--max-clip-seconds", type=float, default=10.0)
    a.set_defaults(func=run_add)
    x = csub.add_parser("aux", help="track the clips of a MANIFEST.tsv folder into a corpus, one subject per person")
    x.add_argument("manifest", type=Path, help="MANIFEST.tsv or its folder (e.g. ../shared/data/aux)")
    x.add_argument("--out", type=Path, help="corpus folder (created; a rerun resumes); required unless --list")
    x.add_argument("--use", choices=("train+ship", "measure-only", "all"), default="train+ship",
                   help="rows by licence: train+ship (default; may train a shipped model), measure-only, all")
    x.add_argument("--exclude-person", action="append", default=[], metavar="PERSON",
                   help="leave this person out (repeatable; e.g. MEAD-M003)")
    x.add_argument("--list", action="store_true", help="print the selected rows and persons, track nothing")
    x.set_defaults(func=run_aux)
    i = csub.add_parser("info", help="subjects, clips, minutes, shared sentences and pairs of a corpus")
    i.add_argument("dir", type=Path)
    i.set_defaults(func=run_info)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_synth(args: argparse.Namespace) -> int:
    from psfa.data.corpus import CorpusError
    from psfa.data.sentences import SENTENCES
    from psfa.data.synth import SynthConfig, synthesize_corpus

    if args.subjects < 1:
        raise UserError("--subjects must be at least 1")
    if not 1 <= args.sentences <= len(SENTENCES):
        raise UserError(f"--sentences must be between 1 and {len(SENTENCES)}")
    try:
        with progress_bar("synth") as progress:
            corpus = synthesize_corpus(args.out, SynthConfig(subjects=args.subjects, sentences=args.sentences,
                                                             seed=args.seed, engine=args.engine),
                                         progress=progress)
    except CorpusError as exc:
        raise UserError(str(exc)) from exc
    sys.stdout.write(f"wrote {len(corpus)} clips ({corpus.minutes:.1f} min) to {corpus.root}\n")
    return 0


def run_add(args: argparse.Namespace) -> int:
    from psfa.data.corpus import CorpusError
    from psfa.tracking.corpus import add_videos

    missing = [str(v) for v in args.videos if not v.is_file()]
    if missing:
        raise UserError(f"no such file: {', '.join(missing)}")
    try:
        with progress_bar("corpus add") as progress:
            infos = add_videos(args.dir, args.videos, progress=progress, subject=args.subject,
                               max_clip_seconds=args.max_clip_seconds)
    except CorpusError as exc:
        raise UserError(str(exc)) from exc
    seconds = sum(i.seconds for i in infos)
    sys.stdout.write(f"added {len(infos)} clips ({seconds:.1f} s) to {args.dir}\n")
    return 0


def run_aux(args: argparse.Namespace) -> int:
    from psfa.data.corpus import CorpusError
    from psfa.data.manifest import USES, read_manifest, select_rows
    from psfa.tracking.corpus import add_manifest_rows

    uses = USES if args.use == "all" else (args.use,)
    rows = select_rows(read_manifest(args.manifest), uses, tuple(args.exclude_person))
    if not rows:
        raise UserError(f"no manifest row has use {args.use!r} after the exclusions")
    if args.list:
        sys.stdout.write("".join(f"{r.person}\t{r.use}\t{r.seconds:.1f}\t{r.path.name}\n" for r in rows))
        return 0
    if args.out is None:
        raise UserError("--out is required (the corpus folder to write)")
    try:
        with progress_bar("corpus aux") as progress:
            infos = add_manifest_rows(args.out, rows, progress=progress)
    except CorpusError as exc:
        raise UserError(str(exc)) from exc
    persons = len({r.person for r in rows})
    sys.stdout.write(f"{len(rows)} videos of {persons} persons in {args.out}; added {len(infos)} clips "
                     f"({sum(i.seconds for i in infos):.1f} s) this run\n")
    return 0


def run_vocaset(args: argparse.Namespace) -> int:
    from psfa.data.corpus import CorpusError
    from psfa.data.vocaset import load_vocaset

    try:
        corpus = load_vocaset(args.src, args.out, transcripts=args.transcripts,
                              same_name_same_sentence=args.same_name_same_sentence)
    except (CorpusError, OSError, KeyError) as exc:
        raise UserError(f"cannot read VOCASET at {args.src}: {exc}") from exc
    sys.stdout.write(f"wrote {len(corpus)} clips ({corpus.minutes:.1f} min) to {corpus.root}\n")
    return 0


def run_info(args: argparse.Namespace) -> int:
    from psfa.data.corpus import Corpus, CorpusError
    from psfa.data.pairing import count_pairs

    try:
        corpus = Corpus(args.dir)
    except CorpusError as exc:
        raise UserError(str(exc)) from exc
    shared, pairs = count_pairs(corpus)
    per_subject = {s: len(corpus.clips_of(s)) for s in corpus.subjects}
    lines = [
        f"corpus    {corpus.root}",
        f"topology  {corpus.topology}",
        f"subjects  {len(corpus.subjects)}",
        f"clips     {len(corpus)}",
        f"minutes   {corpus.minutes:.1f}",
        f"shared sentences (2+ subjects)  {shared}",
        f"cross-subject pairs             {pairs}",
        "clips per subject: " + ", ".join(f"{s}={n}" for s, n in per_subject.items()),
    ]
    sys.stdout.write("\n".join(lines) + "\n")
    return 0
