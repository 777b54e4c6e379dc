"""Batches on a Dask cluster: ``tachyon2mi frames/*.dat -o DIR/ --workers N`` or
``--scheduler ADDRESS`` (tachyon2mi/cluster/).

Behaviour under test:

* the images are the very bytes of the serial batch and of one-file renders;
* each worker compiles a structure's kernels on its first frame of it only;
* a bad frame is reported with its ``file:line:col`` error, the others are written, the
  exit status is 1 and the count is printed; a missing image map is a warning, as in a
  serial render, relayed from the worker;
* a worker killed mid-frame costs nothing: the frame is rendered again elsewhere; a frame
  that kills its worker every time is reported after one retry;
* the output folder holds only complete images (temporaries of killed writers are
  removed) and ``--resume`` renders only the frames whose image is missing;
* without dask.distributed ``--workers``/``--scheduler`` print one line on how to
  install it.

One local cluster (2 worker processes) serves the module; ``--workers 2`` starts its own
once.  Frames are 16x12 pixels.
"""
from __future__ import annotations

import io
import os
import re
import sys

import pytest

from tachyon2mi import cli
from tachyon2mi.bench.frames import parse_stats
from tachyon2mi.cluster import client as cc
from tachyon2mi.cluster import progress as cp
from tachyon2mi.cluster.worker import DIE_HOOK

from conftest import REPO_ROOT

sys.path.insert(0, str(REPO_ROOT / "scenes"))
import gen_frames  # noqa: E402
from test_batch import TINY  # noqa: E402

distributed = pytest.importorskip("distributed", reason="dask.distributed is not installed "
                                  "(pip install 'tachyon2mi[cluster]')")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A 2-process local cluster whose workers die (os._exit) on ``victim.0001.dat`` once
    and on ``doomed.dat`` every time (the test hook of tachyon2mi/cluster/worker.py)."""
    marks = tmp_path_factory.mktemp("marks")
    with cc.environ_kept():
        # set while the cluster lives: the nannies start the replacement workers with it too
        os.environ[DIE_HOOK] = f"victim.0001.dat:{marks / 'victim'},doomed.dat:"
        lc = cc.local_cluster(2)              # as --workers 2 makes it
        lc.marks = marks
        try:
            yield lc
        finally:
            lc.close()
    assert DIE_HOOK not in os.environ and "MALLOC_TRIM_THRESHOLD_" not in os.environ


def make_frames(folder, n, stem="tiny", seed=3):
    folder.mkdir(parents=True, exist_ok=True)
    src = folder / f"{stem}.dat"
    src.write_text(TINY)
    paths = [folder / p for p in gen_frames.write_frames(str(src), n, str(folder / "in"), seed=seed)]
    src.unlink()
    return paths


def run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def images(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


# --------------------------------------------------------------------------- pure parts


def test_movie_key_and_order():
    assert cc.movie_key("/a/run1/dpp.0042.dat") == "/a/run1/dpp"
    assert cc.movie_key("/a/frame12.dat") == "/a/frame"
    assert cc.movie_key("/a/scene.dat") == "/a/scene"
    from tachyon2mi.cluster.worker import FrameJob
    names = ["b.0001.dat", "a.0002.dat", "b.0000.dat", "c.dat", "a.0001.dat"]
    jobs = [FrameJob(k, f"/x/{n}", "", None, None, None, "") for k, n in enumerate(names)]
    assert [j.scene[3:] for j in cc.order_frames(jobs)] == \
        ["b.0001.dat", "b.0000.dat", "a.0002.dat", "a.0001.dat", "c.dat"]


def test_temporaries_are_found_by_the_writer_pattern(tmp_path):
    (tmp_path / ".f.0001.png.abc123.tmp").write_text("half")
    (tmp_path / ".f.0002.png.x.tmp").write_text("other frame")
    (tmp_path / "f.0001.png.tmp").write_text("not ours")
    assert cc.remove_temporaries([str(tmp_path / "f.0001.png")]) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == [".f.0002.png.x.tmp", "f.0001.png.tmp"]


class _Tty(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.parametrize("with_tqdm", [True, False])
def test_progress_bar_on_a_terminal_only(monkeypatch, with_tqdm):
    if with_tqdm:
        pytest.importorskip("tqdm")
    else:
        monkeypatch.setitem(sys.modules, "tqdm", None)     # import tqdm -> ImportError
    tty = _Tty()
    bar = cp.BatchProgress(4, "auto", tty, done=1)
    bar.step(False)
    bar.step(True)
    bar.write("a.dat:1:1: error: bad")
    bar.close()
    text = tty.getvalue()
    assert "a.dat:1:1: error: bad\n" in text
    if with_tqdm:
        assert "3/4" in text and "1 failed" in text and "frame/s" in text
    else:
        assert "frame 3/4" in text and "1 failed" in text and "eta" in text
    pipe = io.StringIO()
    bar = cp.BatchProgress(4, "auto", pipe)
    bar.step(False)
    bar.close()
    assert pipe.getvalue() == ""
    line = cp.summary_line("tachyon2mi", 10, 2, 3, 4.0, 2)
    assert line == ("tachyon2mi: 8 of 10 frames rendered, 2 failed, in 4.0 s (2.00 frames/s) "
                    "on 2 workers (3 skipped: their images exist)")


# --------------------------------------------------------------------------- command line


def test_without_dask_one_line_with_the_install_hint(capsys, tmp_path, monkeypatch):
    frames = make_frames(tmp_path, 2)
    monkeypatch.setitem(sys.modules, "distributed", None)   # import distributed -> ImportError
    for flag in (["--workers", "2"], ["--scheduler", "tcp://127.0.0.1:8786"]):
        rc, out, err = run(capsys, *frames, "-o", f"{tmp_path}/out/", *flag)
        assert rc == 1
        assert err == f"tachyon2mi: error: {flag[0]} needs dask.distributed: " \
                      "pip install 'tachyon2mi[cluster]'\n"
    assert not list((tmp_path / "out").iterdir())


@pytest.mark.parametrize("argv, msg", [
    (["--workers", "2", "--scheduler", "tcp://x:1"], "give one of them"),
    (["--workers", "2", "-camfile", "c.cam"], "-camfile views render in one process"),
    (["--resume", "-nosave"], "not with -nosave"),
    (["--resume", "-camfile", "c.cam"], "not with -camfile"),
    (["--scheduler", "tcp://x:1", "--check"], "--check renders nothing"),
    (["--workers", "0"], "must be >= 1"),
])
def test_usage_errors(capsys, tmp_path, argv, msg):
    rc, _, err = run(capsys, tmp_path / "a.dat", *argv)
    assert rc == 2 and msg in err and "Traceback" not in err


def test_unreachable_scheduler(capsys, tmp_path, monkeypatch):
    frames = make_frames(tmp_path, 1)
    monkeypatch.setattr(cc, "CONNECT_TIMEOUT", "1s")
    rc, _, err = run(capsys, *frames, "-o", f"{tmp_path}/out/", "--scheduler", "tcp://127.0.0.1:9")
    assert rc == 1
    assert err.startswith("error: cannot reach the Dask scheduler at tcp://127.0.0.1:9")
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_local_workers_give_the_serial_and_one_file_bytes(capsys, tmp_path):
    frames = make_frames(tmp_path, 5)
    env = dict(os.environ)
    rc, _, err = run(capsys, *frames, "-o", f"{tmp_path}/cluster/", "--workers", "2", "--stats")
    assert rc == 0, err
    assert "5 of 5 frames rendered, 0 failed" in err and "on 2 workers" in err
    rc, _, err2 = run(capsys, *frames, "-o", f"{tmp_path}/serial/", "-V")
    assert rc == 0, err2
    got, want = images(tmp_path / "cluster"), images(tmp_path / "serial")
    assert sorted(got) == [f"tiny.{k:04d}.png" for k in range(5)]
    assert got == want
    for k in (0, 3):                      # one-file renders, each in a process state of its own
        one = tmp_path / f"one{k}.png"
        assert run(capsys, frames[k], "-o", one, "-V")[0] == 0
        assert one.read_bytes() == got[f"tiny.{k:04d}.png"]
    # per worker: kernels are compiled on its first frame only
    blocks = [b for b in parse_stats(err) if b["target"] != "batch"]
    assert len(blocks) == 5 and sorted(b["frame"] for b in blocks) == [f"{k}/5" for k in range(1, 6)]
    by_worker = {}
    for b in blocks:
        by_worker.setdefault(b["worker"], []).append(b)
    assert len(by_worker) == 2
    for w, bs in by_worker.items():
        bs.sort(key=lambda b: b["worker_frame"])
        assert bs[0]["worker_frame"] == 1
        for b in bs[1:]:
            assert b["kernels"]["compiled"] == 0 and b["kernel_cache"] == "warm", (w, b)
    assert parse_stats(err)[-1]["target"] == "batch" and parse_stats(err)[-1]["workers"] == 2
    # the nannies' variables do not stay behind
    nanny = ("MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS", "PYTHONHASHSEED", "__DASK_PARENT_PID")
    assert {k: os.environ.get(k) for k in nanny} == {k: env.get(k) for k in nanny}


def test_bad_frames_are_reported_and_the_rest_rendered(capsys, tmp_path, cluster):
    frames = make_frames(tmp_path, 5)
    def edit(k, old, new):
        frames[k].write_text(frames[k].read_text().replace(old, new, 1))
    edit(1, "SPHERE CENTER", "SPHERE CENTRE")
    edit(3, "END_SCENE", "INCLUDE nothere.inc\nEND_SCENE")
    # a missing image map is a warning (a white stand-in, as in Tachyon), not a failure
    edit(4, "END_SCENE", "SPHERE CENTER 0 0 2 RAD 0.5 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 "
         "OPACITY 1 COLOR 1 1 1 TEXFUNC 7 nothere.ppm CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1\nEND_SCENE")
    rc, _, err = run(capsys, *frames, "-o", f"{tmp_path}/out/", "--scheduler", cluster.scheduler_address)
    assert rc == 1
    assert re.search(rf"{re.escape(str(frames[1]))}:\d+:\d+: error: ", err), err
    assert re.search(rf"{re.escape(str(frames[3]))}:\d+:\d+: error: included file 'nothere.inc' not found",
                     err), err
    assert re.search(rf"{re.escape(str(frames[4]))}:\d+:\d+: warning: image file 'nothere.ppm' not found", err)
    assert "3 of 5 frames rendered, 2 failed" in err
    assert f"2 of 5 frames failed: {frames[1]}, {frames[3]}" in err
    assert "Traceback" not in err
    assert sorted(images(tmp_path / "out")) == ["tiny.0000.png", "tiny.0002.png", "tiny.0004.png"]


def test_a_worker_killed_mid_frame_loses_nothing(capsys, tmp_path, cluster):
    frames = make_frames(tmp_path, 4, stem="victim")
    rc, _, err = run(capsys, *frames, "-o", f"{tmp_path}/out/", "--scheduler", cluster.scheduler_address)
    assert (cluster.marks / "victim").exists(), "the test hook did not kill a worker"
    assert rc == 0, err
    assert "4 of 4 frames rendered, 0 failed" in err
    got = images(tmp_path / "out")             # images only: no temporary left behind
    assert sorted(got) == [f"victim.{k:04d}.png" for k in range(4)]
    rc, _, err = run(capsys, *frames, "-o", f"{tmp_path}/serial/", "-V")
    assert rc == 0 and images(tmp_path / "serial") == got


def test_resume_renders_only_the_missing_frames(capsys, tmp_path, cluster):
    frames = make_frames(tmp_path, 4)
    out = tmp_path / "out"
    argv = [*frames, "-o", f"{out}/", "--scheduler", cluster.scheduler_address]
    assert run(capsys, *argv)[0] == 0
    first = images(out)
    (out / "tiny.0002.png").unlink()
    (out / ".tiny.0002.png.k1l2m3.tmp").write_bytes(b"half an image")   # a killed writer's
    os.utime(out / "tiny.0000.png", (1_000_000, 1_000_000))
    rc, _, err = run(capsys, *argv, "--resume")
    assert rc == 0, err
    assert "1 of 1 frames rendered, 0 failed" in err and "(3 skipped: their images exist)" in err
    assert images(out) == first
    assert (out / "tiny.0000.png").stat().st_mtime == 1_000_000        # not rewritten
    rc, _, err = run(capsys, *argv, "--resume")
    assert rc == 0 and "all 4 images exist; nothing to render" in err


def test_a_frame_that_kills_every_worker_is_reported(capsys, tmp_path, cluster):
    # the last test on the module's cluster: Dask's nanny may not restart a worker that
    # died on its first task after a restart
    frames = make_frames(tmp_path, 2)
    (tmp_path / "doomed.dat").write_text(TINY)
    rc, _, err = run(capsys, tmp_path / "doomed.dat", *frames, "-o", f"{tmp_path}/out/",
                     "--scheduler", cluster.scheduler_address)
    assert rc == 1
    assert f"{tmp_path / 'doomed.dat'}: error: the worker rendering it died, 2 times" in err
    assert "2 of 3 frames rendered, 1 failed" in err and "ERROR" not in err
    # frames queued behind it on the dying workers are not blamed
    assert sorted(images(tmp_path / "out")) == ["tiny.0000.png", "tiny.0001.png"]


def test_serial_batch_resumes_too(capsys, tmp_path):
    frames = make_frames(tmp_path, 3)
    out = tmp_path / "out"
    assert run(capsys, frames[0], "-o", f"{out}/", "-V")[0] == 0
    os.utime(out / "tiny.0000.png", (1_000_000, 1_000_000))
    rc, _, err = run(capsys, *frames, "-o", f"{out}/", "--resume", "-V")
    assert rc == 0 and "1 of 3 frames skipped" in err
    assert sorted(images(out)) == [f"tiny.{k:04d}.png" for k in range(3)]
    assert (out / "tiny.0000.png").stat().st_mtime == 1_000_000


# --------------------------------------------------------------------------- SLURM (docs/cluster.md)

EXAMPLE = REPO_ROOT / "docs" / "examples" / "slurm_movie.py"
FAKE_SBATCH = """#!/bin/bash
# stand-in sbatch: run the job script on this machine, in a session of its own
n=$(( $(ls "$FAKE_SLURM"/*.pid 2>/dev/null | wc -l) + 1000 ))
cp "$1" "$FAKE_SLURM/$n.sh"
setsid bash "$FAKE_SLURM/$n.sh" > "$FAKE_SLURM/$n.log" 2>&1 < /dev/null &
echo $! > "$FAKE_SLURM/$n.pid"
echo "Submitted batch job $n"
"""
FAKE_SCANCEL = """#!/bin/bash
for j in "$@"; do kill -- -"$(cat "$FAKE_SLURM/$j.pid")" 2>/dev/null; done
exit 0
"""


def _slurm_env(tmp_path):
    pytest.importorskip("dask_jobqueue", reason="dask-jobqueue is not installed "
                        "(pip install 'tachyon2mi[hpc]')")
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    for name, text in (("sbatch", FAKE_SBATCH), ("scancel", FAKE_SCANCEL)):
        (bin_ / name).write_text(text)
        (bin_ / name).chmod(0o755)
    env = dict(os.environ, PATH=f"{bin_}:{os.environ['PATH']}", FAKE_SLURM=str(bin_),
               PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]))
    env.pop(DIE_HOOK, None)
    return env


def test_the_docs_show_the_slurm_example_as_it_is():
    doc = (REPO_ROOT / "docs" / "cluster.md").read_text()
    assert f"```python\n{EXAMPLE.read_text()}```" in doc


def test_slurm_example_job_script(tmp_path):
    import subprocess
    env = _slurm_env(tmp_path)
    p = subprocess.run([sys.executable, str(EXAMPLE), "--dry-run"], capture_output=True, text=True,
                       env=env, cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    script = p.stdout
    for line in ("#SBATCH -p compute", "#SBATCH -A myproject", "#SBATCH --cpus-per-task=16",
                 "#SBATCH -t 02:00:00", "source ~/venv/bin/activate"):
        assert line in script.splitlines(), (line, script)
    worker = [l for l in script.splitlines() if "distributed.cli.dask_worker" in l]
    assert len(worker) == 1 and "--nthreads 1" in worker[0] and "--nanny" in worker[0]
    assert not list((tmp_path / "bin").glob("*.pid"))          # nothing submitted


def test_slurm_example_end_to_end_with_a_stand_in_sbatch(capsys, tmp_path):
    import subprocess
    env = _slurm_env(tmp_path)
    text = EXAMPLE.read_text()
    small = (text.replace("CPUS = 16", "CPUS = 1").replace("jobs=8", "jobs=1")
             .replace("source ~/venv/bin/activate", "true"))
    assert small.count("CPUS = 1 ") == 1 and "jobs=1" in small
    script = tmp_path / "slurm_movie.py"
    script.write_text(small)
    frames = make_frames(tmp_path, 3)
    p = subprocess.run([sys.executable, str(script), "in/*.dat", "movie/"], capture_output=True,
                       text=True, env=env, cwd=tmp_path, timeout=300)
    logs = "".join(f.read_text() for f in (tmp_path / "bin").glob("*.log"))
    assert p.returncode == 0, p.stderr + logs
    assert "3 of 3 frames rendered, 0 failed" in p.stderr and "on 1 worker" in p.stderr
    assert len(list((tmp_path / "bin").glob("*.pid"))) == 1    # one job was submitted
    assert run(capsys, *frames, "-o", f"{tmp_path}/serial/", "-V")[0] == 0
    assert images(tmp_path / "movie") == images(tmp_path / "serial")


# --------------------------------------------------------------------------- the bench part


def test_bench_model_and_generated_section(tmp_path):
    from tachyon2mi.bench import cluster as bc
    # T = t0 + c + max(ceil(n/W) f, n s): worker-bound, then scheduler-bound
    assert bc.predict(200, 8, 0.5, 2.0, 10.0, 0.001) == pytest.approx(10 + 2 + 25 * 0.5)
    assert bc.predict(200, 512, 0.5, 2.0, 10.0, 0.01) == pytest.approx(10 + 2 + 2.0)
    assert re.search(r"\d+ CPUs, (AVX-512, 16|AVX2, 8|SSE[^,]*, 4)-wide float32", bc.cpu_line())
    doc = tmp_path / "cluster.md"
    doc.write_text("# Title\n\ntext\n")
    bc.write_doc("table one", doc)
    bc.write_doc("table two", doc)
    text = doc.read_text()
    assert text.startswith("# Title\n\ntext\n\n## Measured\n\n")
    assert text.count(bc.BEGIN) == 1 and "table two" in text and "table one" not in text
