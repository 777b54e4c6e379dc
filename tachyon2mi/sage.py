"""``tachyon2mi --install-sage``: make the Sage of this Python environment run tachyon2mi
as its ``tachyon``, opt-in and undoable (``--uninstall-sage``).

Why a plain ``tachyon`` on ``PATH`` is not enough: Sage's ``Executable.absolute_filename``
(``sage/features/__init__.py``) first searches ``bin`` below every portion of the
``sage_wheels`` namespace package, and passagemath-tachyon ships its own binary there;
``PATH`` comes last.  A namespace package's portions are found in ``sys.path`` order, so
the installer adds a portion of its own *ahead* of site-packages:

* ``<site-packages>/tachyon2mi_sage/sage_wheels/bin/tachyon`` -- a launcher that runs
  this Python's ``tachyon2mi`` under the name ``tachyon`` (compat mode, :mod:`.compat`);
* ``<site-packages>/tachyon2mi-sage.pth`` -- one ``import`` line that puts
  ``tachyon2mi_sage`` first on ``sys.path``.  That folder holds nothing but the launcher,
  so the only import it can change is ``sage_wheels``.

Nothing else is touched (passagemath's files stay as installed), and merely installing
tachyon2mi changes nobody's Sage.
"""
from __future__ import annotations

import os
import sys
import sysconfig
from typing import Optional

PORTION = "tachyon2mi_sage"
PTH = "tachyon2mi-sage.pth"
# ``-S``: Sage runs the launcher once per picture, and ``site`` (the .pth files of a Sage
# environment, an editable install's import finder) costs 30-100 ms of every start, more
# than the rest of the client; the client needs none of it (standard library only), so the
# launcher finds the package where the installer found it (after ``$PYTHONPATH``) and
# ``client._in_process`` runs ``site`` itself before it falls back to rendering in-process.
LAUNCHER = ("#!{python} -S\n"
            "# written by `tachyon2mi --install-sage`; `tachyon2mi --uninstall-sage` removes it\n"
            "import sys\n"
            "sys.path.append({parent!r})\n"
            "try:\n"
            "    from tachyon2mi.client import main\n"     # through the render server (docs/server.md)
            "except ImportError:\n"                        # the package moved: ask site
            "    import site; site.main()\n"
            "    from tachyon2mi.client import main\n"
            "sys.exit(main())\n")
PARENT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # the folder holding tachyon2mi/


def paths(site: Optional[str] = None):
    """(the .pth file, the portion folder, the launcher) for ``site`` (default: purelib)."""
    site = site or sysconfig.get_paths()["purelib"]
    portion = os.path.join(site, PORTION)
    return (os.path.join(site, PTH), portion,
            os.path.join(portion, "sage_wheels", "bin", "tachyon"))


def install(site: Optional[str] = None, python: str = sys.executable, text: Optional[str] = None) -> str:
    """Write the launcher (``text``, default ours) and the .pth line; returns the launcher's
    path.  (The bench's ``sage`` part installs ``exec tachyon-nox`` the same way.)"""
    pth, portion, launcher = paths(site)
    os.makedirs(os.path.dirname(launcher), exist_ok=True)
    tmp = launcher + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(LAUNCHER.format(python=python, parent=PARENT) if text is None else text)
    os.chmod(tmp, 0o755)
    os.replace(tmp, launcher)
    with open(pth + ".tmp", "w") as fh:
        # executed by site.py at start-up: a portion of sage_wheels ahead of site-packages
        fh.write(f"import sys; sys.path.insert(0, {portion!r}) if {portion!r} not in sys.path else None\n")
    os.replace(pth + ".tmp", pth)
    return launcher


def uninstall(site: Optional[str] = None) -> bool:
    """Remove what :func:`install` wrote; returns whether anything was there."""
    import shutil
    pth, portion, _ = paths(site)
    found = os.path.exists(pth) or os.path.exists(portion)
    if os.path.exists(pth):
        os.unlink(pth)
    shutil.rmtree(portion, ignore_errors=True)
    return found


def sage_tachyon(python: str = sys.executable) -> Optional[str]:
    """The ``tachyon`` that Sage in ``python``'s environment runs, asked of Sage itself in a
    fresh process (None when Sage is not installed there)."""
    import subprocess
    code = "from sage.features.tachyon import Tachyon; print(Tachyon().absolute_filename())"
    r = subprocess.run([python, "-c", code], capture_output=True, text=True)
    return r.stdout.strip() if r.returncode == 0 and r.stdout.strip() else None


def install_command(action: str) -> int:
    """The CLI's ``--install-sage`` / ``--uninstall-sage``."""
    if action == "uninstall":
        found = uninstall()
        now = sage_tachyon()
        print(("removed the Sage launcher" if found else "no Sage launcher was installed")
              + (f"; Sage now runs {now}" if now else ""))
        return 0
    try:
        import importlib.util
        if importlib.util.find_spec("sage") is None:
            print(f"tachyon2mi: error: Sage (passagemath) is not installed in this Python "
                  f"({sys.executable}); run `{sys.executable} -m pip install tachyon2mi` "
                  f"in Sage's environment and `tachyon2mi --install-sage` there", file=sys.stderr)
            return 1
        launcher = install()
    except OSError as e:
        print(f"tachyon2mi: error: cannot write the Sage launcher: {e.strerror or e}"
              f"{f' ({e.filename})' if e.filename else ''}", file=sys.stderr)
        return 1
    now = sage_tachyon()
    if now != launcher:
        print(f"tachyon2mi: error: wrote {launcher}, but Sage runs {now}", file=sys.stderr)
        return 1
    print(f"Sage now runs {launcher} (tachyon2mi as tachyon); undo with tachyon2mi --uninstall-sage")
    return 0
