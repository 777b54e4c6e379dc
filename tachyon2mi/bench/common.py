"""Shared helpers of ``python -m tachyon2mi.bench``: running both renderers, medians,
CSV/JSON output and (optional) matplotlib charts."""
from __future__ import annotations

import csv
import functools
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import List, Optional, Sequence


from .. import conformance as conf

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = Path("/usr/share/doc/tachyon/examples/scenes")
CORPUS = REPO.parent / "shared" / "corpus"
TACHYON = "tachyon-nox"


def drjit_target() -> str:
    """Dr.Jit's LLVM backend on this machine: its target CPU and vector width (lanes), read in
    a child process from drjit-core's C API (drjit 1.5 does not wrap it in Python)."""
    code = ("import ctypes, os\n"
            "from tachyon2mi import llvm\n"
            "llvm.ensure_llvm()\n"
            "import drjit as dr, mitsuba as mi\n"
            "mi.set_variant('llvm_ad_rgb')\n"
            "lib = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), 'libdrjit-core.so'))\n"
            "w, c = lib._Z21jit_llvm_vector_widthv, lib._Z19jit_llvm_target_cpuv\n"
            "w.restype, c.restype = ctypes.c_uint32, ctypes.c_char_p\n"
            "print(c().decode(), w())\n")
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                           env=conf._package_env())
        cpu, width = p.stdout.split()[-2:]
        return f"Dr.Jit LLVM target {cpu}, {width} lanes"
    except (OSError, ValueError, subprocess.TimeoutExpired):
        return "Dr.Jit LLVM target unknown"


@functools.lru_cache(maxsize=None)
def machine_line() -> str:
    """The CPU model, its SIMD width and Dr.Jit's target, for a bench header and its charts."""
    from .. import docs_tables
    return f"{docs_tables.machine().describe()}; {drjit_target()}"


def chart_note(fig, text: str) -> None:
    """Name the machine at the foot of a chart (its timings depend on it)."""
    fig.text(0.005, 0.005, text, fontsize=6, color="0.35", ha="left", va="bottom")


def load() -> str:
    try:
        a, b, c = os.getloadavg()
        return f"load average {a:.2f} {b:.2f} {c:.2f} on {os.cpu_count()} CPUs"
    except OSError:
        return "load average unknown"


def median(xs: Sequence[Optional[float]]) -> Optional[float]:
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def ratio(a, b) -> Optional[float]:
    return a / b if a is not None and b else None


def find_scene(name: str, corpus: bool = True) -> Optional[Path]:
    """A scene by path, or by name in Tachyon's examples or the corpus."""
    p = Path(name)
    if p.suffix == ".dat" and p.exists():
        return p
    for folder in (EXAMPLES, CORPUS) if corpus else (EXAMPLES,):
        q = folder / (name if name.endswith(".dat") else name + ".dat")
        if q.exists():
            return q
    return None


def example_scenes() -> List[Path]:
    return sorted(EXAMPLES.glob("*.dat"))


def corpus_scenes() -> List[Path]:
    return sorted(CORPUS.glob("*.dat"))


# --------------------------------------------------------------------------- renderers


class Work:
    """A temporary folder for one scene's renders (legacy headers cleaned for Tachyon)."""

    def __init__(self, scene: Path):
        self.scene = Path(scene)
        self.dir = tempfile.mkdtemp(prefix="t2mi-bench-")
        text = self.scene.read_text(errors="replace")
        self.ref_scene, self.ref_cwd = conf.reference_input(str(self.scene), text, self.dir)
        self.facts = conf.scene_facts(str(self.scene), text)

    def close(self):
        shutil.rmtree(self.dir, ignore_errors=True)

    def tachyon(self, args: Sequence[str] = (), timeout: float = 600) -> conf.Run:
        out = os.path.join(self.dir, "ref.ppm")
        cmd = [TACHYON, self.ref_scene, "-format", "PPM", "-o", out, "-numthreads", "2"] + list(args)
        return conf.run_renderer(cmd, self.ref_cwd, out, timeout, tachyon=True)

    def ours(self, args: Sequence[str] = (), timeout: float = 600) -> conf.Run:
        out = os.path.join(self.dir, "ours.ppm")
        cmd = [sys.executable, "-m", "tachyon2mi", str(self.scene.resolve()), "-o", out,
               "-format", "PPM", "--stats", "--no-progress", "-V", "--threads", "2"] + list(args)
        return conf.run_renderer(cmd, str(self.scene.resolve().parent), out, timeout,
                                 tachyon=False, env=conf._package_env())

    def compare(self, ref: conf.Run, ours: conf.Run) -> Optional[dict]:
        if ref.image is None or ours.image is None:
            return None
        bg = self.facts.background_u8
        if bg is None and self.facts.source == "corner":
            bg = tuple(int(v) for v in ref.image[0, 0])
        try:
            return conf.compare(ref.image, ours.image, bg)
        except ValueError:
            return None


def tachyon_times(log: str) -> dict:
    """Tachyon's own parse and trace times from its output."""
    out = {}
    for key, pat in (("parse_s", r"Scene Parsing Time:\s+([\d.]+)"),
                     ("preprocess_s", r"Preprocessing Time:\s+([\d.]+)"),
                     ("trace_s", r"Ray Tracing Time:\s+([\d.]+)")):
        m = re.search(pat, log)
        out[key] = float(m.group(1)) if m else None
    return out


# --------------------------------------------------------------------------- output


def write_table(rows: List[dict], out: Optional[Path], name: str) -> None:
    if out is None or not rows:
        return
    out.mkdir(parents=True, exist_ok=True)
    keys: List[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(out / f"{name}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: _plain(r.get(k)) for k in keys})
    with open(out / f"{name}.json", "w") as fh:
        json.dump(rows, fh, indent=1, default=str)
        fh.write("\n")


def _plain(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v, default=str)
    return v


def fmt(v, spec: str = "{:.3g}") -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return spec.format(v)
    return str(v)


def markdown(rows: List[dict], cols: List[tuple]) -> str:
    """cols: (header, key, format)."""
    lines = ["| " + " | ".join(h for h, _, _ in cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(k), f) for _, k, f in cols) + " |")
    return "\n".join(lines)


def pyplot():
    """matplotlib.pyplot with the Agg backend, or None when matplotlib is missing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        return plt
    except ImportError:
        return None


NO_MPL = "matplotlib is not installed: charts skipped, data written as CSV/JSON (pip install matplotlib)"
