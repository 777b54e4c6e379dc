"""Render a movie's frames on a SLURM cluster: python slurm_movie.py 'frames/*.dat' movie/

Run it on the login node, in the folder that holds the frames (a file system the
compute nodes share).  --dry-run prints the job script SLURM would get and submits nothing.
"""
import glob
import sys

from dask_jobqueue import SLURMCluster
from tachyon2mi.cli import main

CPUS = 16                                    # per SLURM job: one worker, Dr.Jit's threads
cluster = SLURMCluster(
    cores=1, processes=1,                    # one Dask thread per worker: one frame at a time
    job_cpu=CPUS, memory="32GB", walltime="02:00:00",
    queue="compute", account="myproject",    # your partition and account
    job_script_prologue=["source ~/venv/bin/activate"],   # where tachyon2mi[hpc] is installed
)
if "--dry-run" in sys.argv:
    print(cluster.job_script())
    sys.exit(0)
cluster.scale(jobs=8)                        # 8 jobs; frames start as soon as one runs
frames, out = sorted(glob.glob(sys.argv[1])), sys.argv[2]
status = main(frames + ["-o", out, "--threads", str(CPUS), "--resume",
                        "--scheduler", cluster.scheduler_address])
cluster.close()
sys.exit(status)
