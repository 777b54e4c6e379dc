"""The batch options ``--workers``, ``--scheduler`` and ``--resume`` of the command line:
their entries in the option table, the combinations refused, and what they change once
the outputs are known (:func:`dispatch`: the frames ``--resume`` skips, the cluster path).
Imported by :mod:`tachyon2mi.cli`; it imports nothing of the renderer or of Dask."""
from __future__ import annotations

import os
import sys
from typing import List, Tuple

# (refused when all of these are given, the message)
REFUSED = (
    (("workers", "scheduler"), "--workers starts a local cluster, --scheduler uses one: give one of them"),
    (("workers", "camfile"), "-camfile views render in one process; --workers/--scheduler take one "
                             "scene file per frame"),
    (("scheduler", "camfile"), "-camfile views render in one process; --workers/--scheduler take one "
                               "scene file per frame"),
    (("workers", "check"), "--check renders nothing: --workers/--scheduler do not apply"),
    (("scheduler", "check"), "--check renders nothing: --workers/--scheduler do not apply"),
    (("resume", "nosave"), "--resume skips scenes whose image exists: not with -nosave"),
    (("resume", "camfile"), "--resume skips scenes whose image exists: not with -camfile"),
)


def options(Opt, render_group: str, output_group: str, integer) -> tuple:
    """The three options' entries (``cli.Opt``) for the command line's table."""
    return (
        Opt(("--workers",), "workers", render_group, "render the frames of a batch on N local worker "
            "processes (Dask; pip install 'tachyon2mi[cluster]')", 1, integer(1), metavar="N"),
        Opt(("--scheduler",), "scheduler", render_group, "render the frames on the Dask cluster at "
            "ADDRESS (e.g. tcp://host:8786); its workers must see the scenes and -o on a shared file "
            "system", 1, metavar="ADDRESS"),
        Opt(("--resume",), "resume", output_group, "skip the scenes whose output image exists (images "
            "are renamed into place when complete, so an interrupted batch goes on where it stopped)"),
    )


def check(args, usage_error) -> None:
    """Raise ``usage_error`` (the command line's UsageError) for a refused combination."""
    for dests, msg in REFUSED:
        if all(args.get(d) for d in dests):
            raise usage_error(msg)


def resume(scenes: List[str], outs: List[str]) -> Tuple[List[str], List[str], int]:
    """The scenes whose image does not exist yet (an image is renamed into place once
    complete, so one that exists is whole), their outputs, and how many were skipped.
    Temporaries left by a killed writer for the frames still to render are removed."""
    from .cluster.client import remove_temporaries
    keep = [(s, o) for s, o in zip(scenes, outs) if not os.path.exists(o)]
    remove_temporaries([o for _, o in keep])
    return [s for s, _ in keep], [o for _, o in keep], len(outs) - len(keep)


def dispatch(args, outs: List[str], spec, ov, opts, verbose):
    """After the outputs are checked: ``--resume`` drops the frames whose image exists
    (from ``args.scenes`` and ``outs``, in place); a cluster batch (``--workers``,
    ``--scheduler``) runs.  The exit status when nothing is left for the serial batch to
    do, else None."""
    prog = "tachyon2mi"
    skipped = 0
    if args.get("resume"):
        args.scenes[:], outs[:], skipped = resume(args.scenes, outs)
        if not args.scenes:
            print(f"{prog}: --resume: all {skipped} images exist; nothing to render", file=sys.stderr)
            return 0
    if args.get("workers") or args.get("scheduler"):
        from .cluster import run_batch
        return run_batch(args.scenes, outs, spec, ov, opts, workers=args.get("workers"),
                         scheduler=args.get("scheduler"), stats=bool(args.get("stats")),
                         verbose=verbose, skipped=skipped)
    if skipped:
        print(f"{prog}: --resume: {skipped} of {skipped + len(outs)} frames skipped (their images exist)",
              file=sys.stderr)
    return None
