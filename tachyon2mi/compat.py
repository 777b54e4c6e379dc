"""Tachyon's contract with its callers: what the program prints and returns when it runs
as ``tachyon`` (the name Sage and VMD call), with ``--tachyon-compat``, or with
``TACHYON2MI_COMPAT=1`` in the environment.

Callers read Tachyon's *stdout* and ignore its exit status, so in this mode:

* stdout carries Tachyon's lines that callers parse -- the banner, whose first line
  holds ``Version 0.99`` (Sage's ``version()`` reads it; 0.99 is the dialect parsed
  here, spec §1), ``Scene Parsing Time``, ``Scene contains N objects.``, the timing
  lines; with ``+V`` also ``Scene contains K non-gridded objects`` and the parser's notes;
* a scene that does not parse (or does not exist) is told on stdout, ending in
  ``Aborting render.``, with exit status 0 (Sage's test for a failed render);
* stderr stays silent unless something is really wrong (a bad option, a failed render
  or write), and then the exit status is non-zero as under tachyon2mi's own name;
* no arguments print the banner and the usage (``modelfile [options]``,
  ``Model file formats supported:``) with status 255, as Tachyon; the single-dash
  ``-version``, ``-help`` and ``-banner`` print theirs with status 0;
* without ``-o`` the image is Tachyon's ``outfile.tga`` (``.ppm``... for ``-format``).

Only the words callers match are Tachyon's; the rest names tachyon2mi.  The CLI's
:func:`tachyon2mi.cli.main` decides the mode from its ``prog``/argv so a relay (a render
server) that passes them on gets the same bytes.
"""
from __future__ import annotations

import os
import sys
from typing import Mapping, Sequence

from . import __version__

FLAG = "--tachyon-compat"
ENV = "TACHYON2MI_COMPAT"
NAMES = ("tachyon",)                 # the executable name Sage and VMD run
DIALECT_VERSION = "0.99"             # Tachyon 0.99b6, the reference (spec §1)
EXIT_NO_ARGS = 255                   # Tachyon's status after printing its usage
DEFAULT_BOUNDTHRESH = 16             # Tachyon's -boundthresh default (its usage text)

BANNER = (f"Tachyon Parallel/Multiprocessor Ray Tracer   Version {DIALECT_VERSION}\n"
          f"tachyon2mi {__version__}: Tachyon's scene files rendered with Mitsuba 3\n"
          + "-" * 60 + "\n")


def wanted(prog: str, argv: Sequence[str], environ: Mapping[str, str] = os.environ) -> bool:
    """Whether to behave as Tachyon: run as ``tachyon``, given FLAG, or ENV set (not 0)."""
    name = os.path.basename(prog)
    if name.lower().endswith(".exe"):
        name = name[:-4]
    return name in NAMES or FLAG in argv or environ.get(ENV, "").strip() not in ("", "0")


def usage(prog: str) -> str:
    from .cli import help_text
    return (f"Usage: {prog} modelfile [options]\n\n"
            "Model file formats supported:\n"
            "  filename.dat        Tachyon scene files\n\n"
            + help_text() + "\n")


INFO = {"-version": lambda prog: DIALECT_VERSION + "\n",
        "-banner": lambda prog: BANNER,
        "-help": lambda prog: BANNER + usage(prog)}


class Report:
    """What a render tells its caller on stdout, hooked into :func:`cli._render_one`."""
    default_stem = "outfile"

    def __init__(self, out, verbose: bool, boundthresh: int = DEFAULT_BOUNDTHRESH):
        self.out = out
        self.verbose = verbose
        self.boundthresh = boundthresh
        self.warnings = out if verbose else None      # parser notes: stdout, with +V only
        self._parsed = None                            # the scene that parsed last

    def _line(self, text: str) -> None:
        self.out.write(text + "\n")
        self.out.flush()

    def _time(self, what: str, seconds) -> None:
        self._line(f"{what:>18}: {float(seconds or 0.0):10.4f} seconds")

    def parsed(self, path: str, scene, seconds: float) -> None:
        self._parsed = path
        self._time("Scene Parsing Time", seconds)
        n = scene.object_count()
        self._line(f"Scene contains {n} objects.")
        if self.verbose and n > self.boundthresh:
            # Tachyon grids the bounded primitives and keeps its point and spot lights
            # outside the grid (measured: balls 3, teapot 2, lattice 6, dna 0)
            self._line(f"Scene contains {len(scene.point_lights)} non-gridded objects")

    def frame(self, stats: dict) -> None:
        self._time("Preprocessing Time", stats.get("compile_s"))
        self._time("Ray Tracing Time", stats.get("render_s"))
        self._time("Image I/O Time", stats.get("write_s"))

    def failed(self, path: str, error) -> bool:
        """A scene that failed to parse is reported here (True); anything later is not."""
        if self._parsed == path:
            return False
        if not os.path.isfile(path):
            self._line(f"Parser failed due to nonexistent input file: {path}")
        else:
            self._line("Parse Error:")
            for line in error.format().splitlines():
                self._line("   " + line)
            self._line("\nParser failed due to an input file syntax error.")
        self._line("Aborting render.")
        return True


def main(argv: Sequence[str], prog: str) -> int:
    """The command line in compat mode (see the module docstring); never raises."""
    from . import cli
    argv = [a for a in argv if a != FLAG]
    out = sys.stdout
    if not argv:
        out.write(BANNER + usage(prog))
        return EXIT_NO_ARGS
    for a in argv:
        if a in INFO:
            out.write(INFO[a](prog))
            return cli.EXIT_OK

    def run() -> int:
        args = cli.parse_args(argv)
        if any(args.get(k) for k in ("help", "version", "check", "sage")):
            return cli._run(args)              # our own information, as tachyon2mi prints it
        out.write(BANNER)
        out.flush()
        report = Report(out, bool(args.get("verbose")),
                        int(args.get("boundthresh", DEFAULT_BOUNDTHRESH)))
        return cli._run(args, report)
    return cli.guarded(run, prog)
