"""Start-up: whole processes of small scenes, first and later invocations, against tachyon-nox.

For each scene (default ``null.dat`` and ``2balls.dat`` of Tachyon's examples) three kinds
of our runs, each paired with a tachyon-nox run of the same scene right after it (pairs
interleaved, medians of the pairs):

* ``first``: ``python -m tachyon2mi SCENE`` with no server running (a fresh socket folder
  each time): the run starts the render server and is served by it;
* ``later``: the same with that server warm (the number the target is about: a second and
  later invocation within Tachyon's time + 0.1 s);
* ``in-process``: ``TACHYON2MI_SERVER=off``, what every run cost before the server.

Plus the interpreter's own floor (``python -c pass``) and the client's import time
(``python -X importtime``), so the difference to Tachyon can be split into Python's start,
the client and the served render.  The table header names the CPU and its SIMD width.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional

from . import common as C

DEFAULT_SCENES = ("null", "2balls")
TARGET_S = 0.1
COLS = [("scene", "scene", "{}"), ("invocation", "kind", "{}"), ("pairs", "n", "{}"),
        ("ours s", "ours_s", "{:.3f}"), ("tachyon-nox s", "tachyon_s", "{:.3f}"),
        ("ours − tachyon s", "diff_s", "{:+.3f}"), ("ratio", "ratio", "{:.2f}"),
        ("≤ tachyon + 0.1 s", "meets", "{}")]


def cpu() -> str:
    """The CPU model, its count and SIMD width (docs_tables.machine)."""
    from .. import docs_tables
    return docs_tables.machine().describe()


def _time(cmd, cwd, env, timeout) -> Optional[float]:
    t = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                       timeout=timeout)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        print(f"startup: {' '.join(map(str, cmd))}: exit status {p.returncode}: "
              f"{p.stderr.decode(errors='replace')[-500:]}", file=sys.stderr)
        return None
    return wall


def _stop_servers(d: str) -> None:
    import json
    for st in Path(d).glob("*.status"):
        try:
            pid = json.loads(st.read_text())["pid"]
            os.kill(pid, signal.SIGTERM)
        except (OSError, ValueError, KeyError):
            continue
        for _ in range(300):
            try:
                os.kill(pid, 0)
                time.sleep(0.05)
            except ProcessLookupError:
                break


def client_import_ms() -> Optional[float]:
    """The client's cumulative import time (``-X importtime``), in ms."""
    p = subprocess.run([sys.executable, "-X", "importtime", "-c", "import tachyon2mi.client"],
                       env=C.conf._package_env(), capture_output=True, text=True, timeout=60)
    m = re.search(r"\|\s*(\d+) \| tachyon2mi\.client\s*$", p.stderr, re.MULTILINE)
    return int(m.group(1)) / 1000 if m else None


def run(scene_names=DEFAULT_SCENES, repeat: int = 5, first_repeat: int = 3, out: Optional[Path] = None,
        timeout: float = 600) -> List[dict]:
    rows = []
    work = tempfile.mkdtemp(prefix="t2mi-startup-")
    base = C.conf._package_env()
    base.pop("TACHYON2MI_SERVER", None)
    try:
        floor = [_time([sys.executable, "-c", "pass"], work, base, 60) for _ in range(repeat)]
        rows.append({"scene": "–", "kind": "python -c pass", "n": repeat, "ours_s": C.median(floor)})
        for name in scene_names:
            scene = C.find_scene(name)
            if scene is None:
                print(f"startup: no scene {name!r}", file=sys.stderr)
                continue
            ours_cmd = [sys.executable, "-m", "tachyon2mi", str(scene), "-o", "ours.ppm", "-format", "PPM"]
            ref_cmd = [C.TACHYON, str(scene), "-o", "ref.ppm", "-format", "PPM"]
            sdir = tempfile.mkdtemp(prefix="s-", dir="/tmp")
            env = dict(base, TACHYON2MI_SERVER_DIR=sdir)
            try:
                kinds = {"first": [], "later": [], "in-process": []}
                for _ in range(first_repeat):
                    _stop_servers(sdir)
                    kinds["first"].append((_time(ours_cmd, work, env, timeout),
                                           _time(ref_cmd, work, env, timeout)))
                _time(ours_cmd, work, env, timeout)              # the server is warm
                off = dict(env, TACHYON2MI_SERVER="off")
                for _ in range(repeat):
                    kinds["later"].append((_time(ours_cmd, work, env, timeout),
                                           _time(ref_cmd, work, env, timeout)))
                    kinds["in-process"].append((_time(ours_cmd, work, off, timeout),
                                                _time(ref_cmd, work, env, timeout)))
            finally:
                _stop_servers(sdir)
                shutil.rmtree(sdir, ignore_errors=True)
            for kind, pairs in kinds.items():
                ours = C.median([a for a, _ in pairs])
                ref = C.median([b for _, b in pairs])
                diff = C.median([a - b for a, b in pairs if a is not None and b is not None])
                rows.append({"scene": scene.stem, "kind": kind, "n": len(pairs), "ours_s": ours,
                             "tachyon_s": ref, "diff_s": diff, "ratio": C.ratio(ours, ref),
                             "meets": ("yes" if diff is not None and diff <= TARGET_S else "no")
                             if kind == "later" else "–"})
    finally:
        shutil.rmtree(work, ignore_errors=True)
    ms = client_import_ms()
    if ms is not None:
        rows.append({"scene": "–", "kind": "client import (python -X importtime)", "n": 1,
                     "ours_s": ms / 1000})
    C.write_table(rows, out, "startup")
    return rows
