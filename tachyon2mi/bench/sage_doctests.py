"""Sage's ``--long`` doctests of its Tachyon interface, with three programs as Sage's ``tachyon``.

The doctests of ``sage/plot/plot3d/tachyon.py``, ``sage/interfaces/tachyon.py`` and
``sage/plot/plot3d/base.pyx`` (``sage-runtests --long --environment=sage.all__sagemath_plot``,
as ``.ci/run`` runs them) render about 80 scenes, one ``tachyon`` process each.  They run
here in interleaved rounds, each round once with every program:

* ``passagemath``: the binary passagemath-tachyon ships (Tachyon 0.99.5);
* ``tachyon-nox``: the Tachyon this project is measured against (0.99b6), put in front of
  it the way ``--install-sage`` puts ours (:mod:`tachyon2mi.sage`, a launcher that
  ``exec``\\ s it);
* ``tachyon2mi``: our launcher (``--install-sage``), through a render server of the
  bench's own, started and warmed before the first timed run.

The two Tachyons differ in what they accept: 0.99.5 rejects ``PERSPECTIVE_DOF``'s
``FOCALLENGTH`` (a parse error, the picture is not drawn, the doctest does not look), which
0.99b6 and tachyon2mi render, so passagemath's binary skips two depth-of-field pictures
(antialiasing 4, 800×350) that the other two draw.

Each run reports the wall time and the CPU time (user + system) of the doctest process
tree, plus, for tachyon2mi, the CPU of the server's workers (its status file's
``worker_cpu_s``; a served render runs outside the caller's process tree).  Sage's
environment is left as it was found: the launcher and ``.pth`` file that were there
before (if any) are put back byte for byte.
"""
from __future__ import annotations

import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional

from . import common as C

FILES = ("plot/plot3d/tachyon.py", "interfaces/tachyon.py", "plot/plot3d/base.pyx")
PROGRAMS = ("passagemath", "tachyon-nox", "tachyon2mi")
TARGET = 1.5
COLS = [("program as Sage's tachyon", "program", "{}"), ("runs", "n", "{}"),
        ("wall s", "wall_s", "{:.1f}"), ("CPU s", "cpu_s", "{:.1f}"),
        ("tests passed", "passed", "{}"), ("wall / tachyon-nox", "wall_ratio", "{:.2f}"),
        ("CPU / tachyon-nox", "cpu_ratio", "{:.2f}"), ("wall / passagemath", "wall_vs_pm", "{:.2f}")]
PKG_PARENT = str(Path(__file__).resolve().parent.parent.parent)


def find_sage_python(explicit: Optional[str] = None):
    """(python, None) of a Sage (passagemath) environment, or (None, why not)."""
    cands = [explicit] if explicit else [os.environ.get("TACHYON2MI_SAGE_PYTHON"), sys.executable]
    for py in filter(None, cands):
        if not shutil.which(py):
            continue
        r = subprocess.run([py, "-c", "import sage.features.tachyon"], capture_output=True)
        runtests = Path(py).parent / "sage-runtests"
        if r.returncode == 0 and runtests.exists():
            return py, None
    return None, ("no Sage (passagemath) found: pass --sage-python PYTHON or set "
                  "$TACHYON2MI_SAGE_PYTHON to a Python that has passagemath-plot, "
                  "passagemath-tachyon and passagemath-repl (and sage-runtests beside it)")


def _in_sage(py: str, code: str) -> str:
    """Run ``code`` in Sage's Python with this package importable; returns its stdout."""
    env = dict(os.environ, PYTHONPATH=PKG_PARENT)
    r = subprocess.run([py, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    if r.returncode != 0:
        raise RuntimeError(f"{py} -c ...: {r.stderr.strip()[-500:]}")
    return r.stdout.strip()


def _saved(paths) -> dict:
    return {p: (Path(p).read_bytes() if os.path.isfile(p) else None) for p in paths}


def _restore(py: str, saved: dict) -> None:
    _in_sage(py, "from tachyon2mi import sage; sage.uninstall()")
    for p, data in saved.items():
        if data is not None:
            os.makedirs(os.path.dirname(p), exist_ok=True)
            Path(p).write_bytes(data)
            if p.endswith("tachyon"):
                os.chmod(p, 0o755)


def _install(py: str, program: str) -> None:
    if program == "passagemath":
        code = "from tachyon2mi import sage; sage.uninstall()"
    elif program == "tachyon-nox":
        nox = shutil.which(C.TACHYON)
        text = f'#!/bin/sh\nexec {nox} "$@"\n'
        code = f"from tachyon2mi import sage; sage.install(text={text!r})"
    else:
        code = "from tachyon2mi import sage; sage.install()"
    _in_sage(py, code)


def _server_cpu(sdir: str) -> float:
    """CPU seconds of every server in ``sdir``: the parent's own and its exited workers'."""
    total = 0.0
    tick = os.sysconf("SC_CLK_TCK")
    for st in Path(sdir).glob("*.status"):
        try:
            d = json.loads(st.read_text())
            total += d.get("worker_cpu_s", 0.0)
            with open(f"/proc/{d['pid']}/stat") as fh:
                f = fh.read().rsplit(")", 1)[1].split()
            total += (int(f[11]) + int(f[12])) / tick
        except (OSError, ValueError, KeyError, IndexError):
            continue
    return total


def _doctests(py: str, sp: str, env: dict, timeout: float) -> dict:
    cmd = [str(Path(py).parent / "sage-runtests"), "--long", "--environment=sage.all__sagemath_plot"]
    cmd += [os.path.join(sp, f) for f in FILES]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    tests = sum(int(n) for n in re.findall(r"\[(\d+) tests?,", r.stdout))
    ok = r.returncode == 0 and "All tests passed!" in r.stdout
    if not ok:
        print(f"sage: doctests failed (exit status {r.returncode}):\n{r.stdout[-3000:]}", file=sys.stderr)
    return {"wall_s": wall, "cpu_s": cpu, "tests": tests, "ok": ok}


def run(sage_python: Optional[str] = None, repeat: int = 1, out: Optional[Path] = None,
        timeout: float = 1800, programs=PROGRAMS) -> List[dict]:
    py, why = find_sage_python(sage_python)
    if py is None:
        print(f"sage: skipped: {why}")
        return []
    sp = _in_sage(py, "import sage, os; print(os.path.join(os.path.dirname(sage.__path__[0]), 'sage'))")
    kept = json.loads(_in_sage(py, "import json; from tachyon2mi import sage; print(json.dumps(sage.paths()))"))
    saved = _saved([kept[0], kept[2]])
    sdir = tempfile.mkdtemp(prefix="t2mi-sage-")
    env = {k: v for k, v in os.environ.items() if k not in ("TACHYON2MI_SERVER", "PYTHONPATH")}
    env["TACHYON2MI_SERVER_DIR"] = sdir
    env["PYTHONPATH"] = PKG_PARENT      # Sage's processes (and so the launcher) import this package
    runs = {p: [] for p in programs}
    try:
        if "tachyon2mi" in programs:         # start and warm the server: not part of the timing
            _install(py, "tachyon2mi")
            launcher = kept[2]
            warm = Path(sdir) / "warm.dat"
            warm.write_text("BEGIN_SCENE RESOLUTION 8 8 CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 "
                            "RAYDEPTH 1 CENTER 0 0 -3 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA "
                            "SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 1 DIFFUSE 0 SPECULAR 0 "
                            "OPACITY 1 COLOR 1 1 1 TEXFUNC 0 END_SCENE\n")
            subprocess.run([launcher, str(warm), "-format", "PNG", "-o", str(Path(sdir) / "warm.png")],
                           env=env, capture_output=True, timeout=600)
        for i in range(repeat):
            for program in programs:
                _install(py, program)
                cpu0 = _server_cpu(sdir)
                print(f"sage: round {i + 1}/{repeat}: {program} ({C.load()})", flush=True)
                res = _doctests(py, sp, env, timeout)
                res["cpu_s"] += _server_cpu(sdir) - cpu0
                print(f"sage:   {res['wall_s']:.1f} s wall, {res['cpu_s']:.1f} s CPU, {res['tests']} tests, "
                      f"{'passed' if res['ok'] else 'FAILED'}", flush=True)
                runs[program].append(res)
    finally:
        _restore(py, saved)
        from .startup import _stop_servers
        _stop_servers(sdir)
        shutil.rmtree(sdir, ignore_errors=True)
    rows = []
    med = {p: (C.median([r["wall_s"] for r in rs]), C.median([r["cpu_s"] for r in rs]))
           for p, rs in runs.items() if rs}
    for p, rs in runs.items():
        if not rs:
            continue
        w, c = med[p]
        nox = med.get("tachyon-nox", (None, None))
        pm = med.get("passagemath", (None, None))
        rows.append({"program": p, "n": len(rs), "wall_s": w, "cpu_s": c,
                     "passed": "/".join(str(r["tests"]) if r["ok"] else "FAILED" for r in rs),
                     "wall_ratio": C.ratio(w, nox[0]), "cpu_ratio": C.ratio(c, nox[1]),
                     "wall_vs_pm": C.ratio(w, pm[0])})
    C.write_table(rows, out, "sage")
    return rows


def verdict(rows: List[dict]) -> str:
    """One line: tachyon2mi's ratio to tachyon-nox against the target."""
    ours = next((r for r in rows if r["program"] == "tachyon2mi"), None)
    if not ours or ours.get("wall_ratio") is None:
        return ""
    met = lambda v: "met" if v is not None and v <= TARGET else "not met"
    return (f"tachyon2mi / tachyon-nox: wall {ours['wall_ratio']:.2f} ({met(ours['wall_ratio'])}), "
            f"CPU {ours['cpu_ratio']:.2f} ({met(ours['cpu_ratio'])}); target ≤ {TARGET}")
