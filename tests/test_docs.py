"""The documentation stays true to the code: README.md and docs/*.md.

* README.md is a user's manual: at most 300 lines, no dates or "tonight", and the two set-up
  commands that .ci/run and a new user rely on;
* every relative link in README.md and docs/*.md names a file that exists (and a heading that
  exists, for links with an anchor into our pages); pages that other work supplies are listed
  in ``EXPECTED_ELSEWHERE`` and skip, with the reason, until they are merged;
* every generated section (``tachyon2mi.docs_tables``) matches the code: the option table ==
  ``cli.OPTIONS``, the bench part list == the bench's ``PARTS``, the derived summaries == what
  ``python -m tachyon2mi.docs_tables`` makes of the measured tables; the scene rows of
  docs/accuracy.md and docs/performance.md == the scenes ``conformance --all`` finds, the rows of
  docs/stability.md == its cases; and each measured section names the CPU and its SIMD width;
* ``write_section``, ``read_section`` and ``machine`` themselves, on temporary files.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from tachyon2mi import cli, conformance, docs_tables as dt
from tachyon2mi.bench import stability
from tachyon2mi.bench.__main__ import PARTS, docs_section

from conftest import REPO_ROOT

README = REPO_ROOT / "README.md"
DOCS = REPO_ROOT / "docs"
PAGES = [README] + sorted(DOCS.glob("*.md"))

# Pages that README.md links to and other branches of this work supply; the lead merges them
# before landing.  Once a page exists it is checked like any other.
EXPECTED_ELSEWHERE = {"docs/callers.md", "docs/native.md", "docs/native-spheres.md", "docs/server.md",
                      "docs/cluster.md", "docs/parsing.md"}

SET_UP = ("pip install . && tachyon2mi scenes/two_spheres.dat",
          "pip install '.[test]' && python3 -m pytest")

_DATE = re.compile(r"\b(20\d\d-\d\d-\d\d|\d{1,2}:\d\d UTC|tonight|this (morning|evening|afternoon)|"
                   r"yesterday|today)\b", re.IGNORECASE)
_LINK = re.compile(r"\]\(([^)\s]+)\)")
_SIMD = re.compile(r" on .+, \d+ CPUs, (AVX-512, 16|AVX2, 8|AVX, 8|SSE4\.2, 4|NEON, 4)-wide float32 \(|"
                   r" on .+, \d+ CPUs, unknown \(")


def _rel(p: Path) -> str:
    return str(p.relative_to(REPO_ROOT))


# --------------------------------------------------------------------------- the README


def test_readme_is_short():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= 300, f"README.md has {n} lines (at most 300: depth goes to docs/)"


def test_readme_keeps_the_two_set_up_commands():
    text = README.read_text(encoding="utf-8")
    for command in SET_UP:
        assert command in text, f"README.md lost the set-up command {command!r}"
    ci = (REPO_ROOT / ".ci" / "run").read_text()
    assert "-m pytest" in ci and "'.[test]'" in ci, ".ci/run no longer runs the README's test command"


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_no_dates_or_history(page):
    hits = [f"{_rel(page)}:{i}: {m.group(0)!r}" for i, line in enumerate(page.read_text(encoding="utf-8")
                                                                            .splitlines(), 1)
            for m in _DATE.finditer(line)]
    assert not hits, "dates or 'tonight'-style history in the docs:\n" + "\n".join(hits)


# --------------------------------------------------------------------------- links


def _slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading."""
    s = re.sub(r"[`*_]", "", heading.strip().lower())
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def _anchors(page: Path) -> set:
    return {_slug(m.group(1)) for m in re.finditer(r"^#+ (.+)$", page.read_text(encoding="utf-8"), re.M)}


def _links():
    out = []
    for page in PAGES:
        for target in _LINK.findall(page.read_text(encoding="utf-8")):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            out.append(pytest.param(page, target, id=f"{_rel(page)}->{target}"))
    return out


@pytest.mark.parametrize("page,target", _links())
def test_relative_link_resolves(page, target):
    path, _, anchor = target.partition("#")
    dest = (page.parent / path).resolve()
    rel = os.path.relpath(dest, REPO_ROOT)
    if not dest.exists() and rel in EXPECTED_ELSEWHERE:
        pytest.skip(f"{rel}: supplied by another branch, not merged here yet")
    assert dest.exists(), f"{_rel(page)} links to {target}, which does not exist"
    if anchor and dest.suffix == ".md":
        assert anchor in _anchors(dest), f"{_rel(page)} links to {target}: no such heading in {rel}"


def test_readme_links_every_docs_page():
    text = README.read_text(encoding="utf-8")
    for page in sorted(DOCS.glob("*.md")):
        assert f"]({_rel(page)}" in text, f"README.md does not link {_rel(page)}"


# --------------------------------------------------------------------------- generated sections


def test_code_made_sections_are_current():
    stale = dt.stale_sections()
    assert not stale, ("generated sections out of date (run `python -m tachyon2mi.docs_tables`):\n"
                       + "\n".join(stale))


def test_option_table_lists_every_option():
    table = dt.read_section(DOCS / "options.md", dt.OPTIONS_SECTION)
    assert table is not None, "docs/options.md has no generated option table"
    assert sorted(dt.option_names(table)) == sorted(n for o in cli.OPTIONS for n in o.names)


def test_readme_option_index_lists_every_option():
    index = dt.read_section(README, dt.OPTIONS_INDEX)
    assert index is not None, "README.md has no generated option index"
    assert sorted(dt.index_names(index)) == sorted(n for o in cli.OPTIONS for n in o.names)


def test_part_table_lists_every_bench_part():
    table = dt.read_section(DOCS / "performance.md", dt.PARTS_SECTION)
    assert table is not None, "docs/performance.md has no generated part list"
    assert dt.part_names(table) == list(PARTS)


def test_section_names_agree_with_their_commands():
    assert dt.CONFORMANCE_SECTION == conformance.DOCS_SECTION
    assert dt.BENCH_SCENES_SECTION == docs_section("scenes")


def _scene_rows(page: Path, name: str):
    text = dt.read_section(page, name)
    if text is None or not dt.table_rows(text):
        pytest.fail(f"{_rel(page)} has no generated table {name!r}: run it with --write-docs {_rel(page)}")
    return text, [r["scene"] for r in dt.table_rows(text)]


def _expected_scenes():
    """The stems `conformance --all` finds, per folder that exists here; skip when neither does."""
    groups = []
    for folder in (conformance.EXAMPLES, conformance.CORPUS):
        if os.path.isdir(folder):
            groups.append(sorted(n[:-4] for n in os.listdir(folder) if n.endswith(".dat")))
    if not groups:
        pytest.skip("neither Tachyon's examples nor ../shared/corpus is here: no scene list to compare")
    return groups


@pytest.mark.parametrize("page,name", [(DOCS / "accuracy.md", dt.CONFORMANCE_SECTION),
                                       (DOCS / "performance.md", dt.BENCH_SCENES_SECTION)],
                         ids=["accuracy", "performance"])
def test_scene_tables_list_every_scene(page, name):
    text, rows = _scene_rows(page, name)
    m = re.search(r"--exclude[ =](\S+?)`? ", text.splitlines()[0])     # named in the header's command
    left_out = set(m.group(1).split(",")) if m else set()
    known = {s for group in _expected_scenes() for s in group}
    assert not left_out - known, f"{_rel(page)} leaves out scenes that do not exist: {left_out - known}"
    if os.path.isdir(conformance.EXAMPLES) and os.path.isdir(conformance.CORPUS):
        assert set(rows) <= known, f"{_rel(page)} lists scenes the code no longer finds: {set(rows) - known}"
    for group in _expected_scenes():
        group = [s for s in group if s not in left_out]
        assert [r for r in rows if r in group] == group, \
            f"{_rel(page)}'s table does not list these scenes as the code finds them: rerun `{name}`"
    assert _SIMD.search(text.splitlines()[0]), f"{_rel(page)}: the table's first line names no CPU and SIMD width"


def test_stability_table_lists_every_case():
    text = dt.read_section(DOCS / "stability.md", stability.DOCS_SECTION)
    assert text is not None, "docs/stability.md has no generated tables"
    first = [r["case"] for r in dt.table_rows(text)]
    assert first == [stability.precision_case(n, d) for n in stability.PRECISION_SCENES
                     for d in [0.0] + stability.OFFSETS]
    cases = re.findall(r"^\| (.+?) \| ", text.split("| case | what happens |", 1)[1], re.M)
    assert cases == list(stability.CASES)
    assert _SIMD.search(text.splitlines()[0])


# --------------------------------------------------------------------------- the helpers


def test_write_section_creates_replaces_and_appends(tmp_path):
    page = tmp_path / "p.md"
    assert dt.write_section(page, "cmd a", "| x |\n")
    assert page.read_text() == "<!-- generated by cmd a: begin -->\n| x |\n<!-- generated by cmd a: end -->\n"
    page.write_text("# T\n\nbefore\n\n" + page.read_text() + "\nafter\n")
    assert dt.write_section(page, "cmd a", "| y |")                       # a newline is added
    assert not dt.write_section(page, "cmd a", "| y |\n")                 # unchanged: not rewritten
    assert page.read_text() == ("# T\n\nbefore\n\n<!-- generated by cmd a: begin -->\n| y |\n"
                                "<!-- generated by cmd a: end -->\n\nafter\n")
    assert dt.write_section(page, "cmd b", "z")
    assert dt.sections(page) == {"cmd a": "| y |\n", "cmd b": "z\n"}
    assert dt.read_section(page, "cmd c") is None and dt.read_section(tmp_path / "none.md", "x") is None
    assert sorted(os.listdir(tmp_path)) == ["p.md"]                        # no temporary left behind
    with pytest.raises(ValueError):
        dt.write_section(page, "bad -->", "x")


def test_machine_reads_model_and_simd_width(tmp_path):
    info = tmp_path / "cpuinfo"
    for flags, simd, lanes in (("fpu sse4_2 avx avx2 fma", "AVX2", 8), ("avx2 avx512f avx512bw", "AVX-512", 16),
                               ("fpu sse4_2", "SSE4.2", 4), ("fpu", "unknown", 0)):
        info.write_text(f"processor\t: 0\nmodel name\t: Test  CPU 9000\nflags\t\t: {flags}\n\n"
                        f"processor\t: 1\nmodel name\t: Test  CPU 9000\nflags\t\t: {flags}\n")
        m = dt.machine(str(info))
        assert (m.model, m.simd, m.lanes) == ("Test CPU 9000", simd, lanes)
    assert dt.machine(str(tmp_path / "missing")).model == "unknown CPU"
    assert _SIMD.search(dt.header("cmd").splitlines()[0])


def test_merged_help_of_flag_runs():
    assert dt._merged_help(["shader mode FULL (x)", "shader mode LOW (x)"]) == "shader mode FULL / LOW (x)"
    assert dt._merged_help(["a b", "a b"]) == "a b"
    assert dt._merged_help(["clamp to 0..1", "map min..max to 0..1 with care"]) == \
        "clamp to 0..1; map min..max to 0..1 with care"


def test_table_rows_reads_a_generated_table():
    text = "Output of `x`.\n\n| scene | status |\n|---|---|\n| a | pass |\n| b | fail |\n\nmore\n"
    assert dt.table_rows(text) == [{"scene": "a", "status": "pass"}, {"scene": "b", "status": "fail"}]


def test_a_new_option_or_part_makes_the_tables_stale(monkeypatch):
    import tachyon2mi.bench.__main__ as bench_main
    new = cli.Opt(("--frobnicate",), "frobnicate", cli.G_RENDER, "a new option")
    monkeypatch.setattr(cli, "OPTIONS", cli.OPTIONS + (new,))
    monkeypatch.setattr(bench_main, "PARTS", tuple(PARTS) + ("minimal",))
    stale = dt.stale_sections()
    assert any(dt.OPTIONS_SECTION in s for s in stale) and any(dt.PARTS_SECTION in s for s in stale)
    assert any(dt.OPTIONS_INDEX in s for s in stale)
    assert "--frobnicate" in dt.option_names(dt.options_table())
    assert "--frobnicate" in dt.index_names(dt.options_index())


def test_readme_python_example_runs(tmp_path):
    """The README's one complete example, run as written (in a scratch folder): it recovers the
    texture colour of scenes/two_spheres.dat."""
    pytest.importorskip("mitsuba")
    import subprocess
    import sys
    code = re.search(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S).group(1)
    code = code.replace('"scenes/two_spheres.dat"', repr(str(REPO_ROOT / "scenes" / "two_spheres.dat")))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT)] + [os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    rgb = [float(x) for x in re.findall(r"[-\d.]+(?:e[-+]?\d+)?", p.stdout.split("color", 1)[1])][:3]
    assert max(abs(a - b) for a, b in zip(rgb, (0.9, 0.15, 0.1))) < 0.01, p.stdout
    assert (tmp_path / "fitted.png").is_file()
