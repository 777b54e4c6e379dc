"""The batch options ``--workers``, ``--scheduler`` and ``--resume`` on the command line:
the combinations refused, and ``--resume``'s choice of the frames still to render (for
serial and cluster batches alike)."""
from __future__ import annotations

import os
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
