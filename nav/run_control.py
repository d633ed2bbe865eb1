"""Run control for ``nav.train``: how a run stops (SIGINT / SIGTERM, a diverged loss) and the lock that keeps a
second trainer out of a run directory."""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from nav.checkpoint import CheckpointError


class RunInterrupted(RuntimeError):
    """SIGINT / SIGTERM stopped the run after writing ``checkpoints/last.pt``; ``exit_code`` is 128 + signal."""

    def __init__(self, signame: str, exit_code: int, frames: int, run_dir: Path):
        super().__init__(f"{signame}: stopped at {frames} frames with checkpoints/last.pt written; "
                         f"resume with resume={run_dir}")
        self.exit_code = exit_code


class NonFiniteError(RuntimeError):
    """A loss or gradient became NaN/inf more often than ``optim.max_nonfinite_updates`` allows."""


class StopSignal:
    """SIGINT and SIGTERM (how Slurm stops a job) ask the loop to stop after the current update; a second one
    exits at once (exit code 128 + signal, no checkpoint). Restores the previous handlers on exit."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.received: int | None = None
        self._previous: dict = {}

    def _handle(self, signum, frame):
        if self.received is not None:
            os._exit(128 + signum)  # second signal: now (workers die with their parent: nav.collectors.guard)
        self.received = signum
        # os.write, not print: a handler that writes to a Python stream the loop is writing to raises
        # "reentrant call" at an arbitrary point of the loop
        os.write(2, f"[nav.train] {signal.Signals(signum).name}: writing checkpoints/last.pt and stopping "
                    f"(send it again to exit at once)\n".encode())

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():  # signal handlers live in the main thread
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        for s, h in self._previous.items():
            signal.signal(s, h)
        return False

    @property
    def name(self) -> str:
        return signal.Signals(self.received).name if self.received is not None else ""

    @classmethod
    def exit_stopped(cls, code: int):
        """The CLI's exit after a stopped run (``checkpoints/last.pt`` written, workers stopped): exit now with
        ``code`` (128 + signal). The interpreter's own exit first spent ~2 s tearing torch down with the default
        handlers back, so a second Ctrl-C then killed it with -2 instead of 130. The atexit handlers
        (multiprocessing's: the forkserver, the resource tracker) and logging's shutdown still run, and a signal
        during them exits at once with 128 + signal."""
        if threading.current_thread() is threading.main_thread():
            for s in cls.SIGNALS:
                signal.signal(s, lambda signum, frame: os._exit(128 + signum))
        atexit._run_exitfuncs()
        logging.shutdown()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(code)


class RunLock:
    """An exclusive ``flock`` on ``<run dir>/.lock`` while a process trains the run: a second trainer of the same
    directory (a sweep started twice, a resume beside the original) is refused instead of corrupting it. The
    kernel drops the lock when the process dies, so a crash never leaves a stale lock."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / ".lock"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "a+")
        try:
            fcntl.flock(self._f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._f.close()
            raise CheckpointError(f"run {run_dir} is being trained by another process right now (it holds "
                                  f"{self.path}); wait for it, or stop it first") from None
        self._f.seek(0)
        self._f.truncate()
        self._f.write(str(os.getpid()))
        self._f.flush()

    def release(self) -> None:
        self._f.close()

    @staticmethod
    def held(run_dir: Path) -> bool:
        path = Path(run_dir) / ".lock"
        if not path.is_file():
            return False
        with open(path) as f:
            try:
                fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            return False
