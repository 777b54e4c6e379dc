"""The progress display of a batch sent to a cluster: a bar on a terminal, nothing on a pipe.

On a terminal (or with ``--progress``) the bar shows frames done of the total, the
failed count, the rate and the time left: tqdm's bar when tqdm is installed, otherwise
the serial batch's one-line display (``cli._Batch``).  Lines printed during the batch
(errors, per-frame lines) go above the bar.  The summary line at the end is
:func:`summary_line`, printed in every case.
"""
from __future__ import annotations

import sys
from typing import Optional


class BatchProgress:
    def __init__(self, total: int, mode: str, stream=None, done: int = 0):
        from ..cli import _Batch
        self.stream = stream or sys.stderr
        self.total = total
        self.done = done
        self.failed = 0
        self._line = _Batch(total, mode, False, stream=self.stream)
        self._line.done = done
        self._bar = None
        if self._line.on:
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self._bar = tqdm(total=total, initial=done, unit="frame", file=self.stream,
                                 dynamic_ncols=True, smoothing=0.1, leave=True)

    def step(self, failed: bool) -> None:
        self.done += 1
        self.failed += bool(failed)
        if self._bar is not None:
            if failed:
                self._bar.set_postfix_str(f"{self.failed} failed", refresh=False)
            self._bar.update(1)
            return
        self._line.done = self.done
        if failed:
            self._line.failed.append("")
        self._line.clear()
        self._line.show()

    def write(self, text: str) -> None:
        """Print lines above the bar."""
        text = text.rstrip("\n")
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
            return
        self._line.clear()
        self.stream.write(text + "\n")
        self.stream.flush()
        self._line.show()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        else:
            self._line.finish()


def summary_line(prog: str, total: int, failed: int, skipped: int, seconds: float,
                 workers: Optional[int]) -> str:
    """E.g. ``tachyon2mi: 198 of 200 frames rendered, 2 failed, in 41.3 s (4.79 frames/s) on 2 workers``."""
    done = total - failed
    rate = done / seconds if seconds > 0 else 0.0
    skip = f" ({skipped} skipped: their images exist)" if skipped else ""
    on = f" on {workers} worker{'s' if workers != 1 else ''}" if workers is not None else ""
    return (f"{prog}: {done} of {total} frames rendered, {failed} failed, in {seconds:.1f} s "
            f"({rate:.2f} frames/s){on}{skip}")
