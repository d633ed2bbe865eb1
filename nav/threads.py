"""Learner threads that follow the machine's load (``collector.learner_threads: auto``, the default).

Why: torch's default is one intra-op thread per core, and its OpenMP threads spin while they wait. With another
busy process on the same cores (a second sweep job, an evaluation, an editor's indexer) a 2-thread learner on
2 cores collapsed to 4 updates/s, against 154 with 1 thread (measured here; ``experiments/bench_threads.py``).
A fixed choice is wrong one way or the other: 1 thread leaves a core idle when the run is alone, all cores
collapse when it is not. So the learner re-decides every ``every_s`` seconds: ``cores - busy`` threads, where
``busy`` is the number of cores used by other processes over the last window (system CPU time minus this
process tree's, from psutil), at least 1. Two runs side by side both see the other busy and both settle at
``cores - 1`` (1 on 2 cores); alone, a run uses every core. The collector workers are this process's children
and alternate with the learner (a sync collector), so they are not counted as others.
"""

from __future__ import annotations

import os
import time

import psutil
import torch


def _tree_cpu_seconds(proc: psutil.Process) -> float:
    """CPU seconds (user + system) of a process, its live descendants and its reaped children (a child that
    exits must not take its CPU history out of "ours" and make the others look busier)."""
    total = 0.0
    for p in [proc, *proc.children(recursive=True)]:
        try:
            t = p.cpu_times()
            total += t.user + t.system
            if p is proc:
                total += t.children_user + t.children_system
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return total


class AdaptiveThreads:
    """``tick()`` after every update (a clock read unless ``every_s`` has passed); it calls
    ``torch.set_num_threads`` when the load asks for it."""

    def __init__(self, every_s: float = 5.0, cores: int | None = None, busy_threshold: float = 0.5,
                 first_sample_s: float = 0.5):
        self.every_s = float(every_s)
        self.cores = int(cores or len(os.sched_getaffinity(0)))
        self.busy_threshold = float(busy_threshold)  # a core counts as taken once others use this much of it
        self._proc = psutil.Process()
        self.threads = self.cores
        self.last_others: float | None = None  # cores the others used in the last decided window
        # the first decision comes from a short sample before any update: starting at every core beside a busy
        # neighbour would spend the first window in the collapse (measured: 10 updates in 4.7 s)
        every, self.every_s = self.every_s, float(first_sample_s)
        self._last_t = time.monotonic()
        self._last_sys = self._system_busy_seconds()
        self._last_own = _tree_cpu_seconds(self._proc)
        time.sleep(first_sample_s)
        self.threads = -1
        if self.tick() < 1:  # no window measured (a clock that did not move): every core
            self.threads = self.cores
            torch.set_num_threads(self.cores)
        self.every_s = every

    @staticmethod
    def _system_busy_seconds() -> float:
        t = psutil.cpu_times()
        return t.user + t.system + getattr(t, "nice", 0.0) + getattr(t, "irq", 0.0) + getattr(t, "softirq", 0.0)

    def others_busy_cores(self) -> float | None:
        """Cores used by other processes since the last call (None until ``every_s`` has passed)."""
        now = time.monotonic()
        dt = now - self._last_t
        if dt < self.every_s:
            return None
        sys_busy, own = self._system_busy_seconds(), _tree_cpu_seconds(self._proc)
        others = max(0.0, (sys_busy - self._last_sys) - (own - self._last_own)) / dt
        self._last_t, self._last_sys, self._last_own = now, sys_busy, own
        return others

    def tick(self) -> int:
        """Re-decide the thread count if a window has passed; returns the threads in use."""
        others = self.others_busy_cores()
        if others is not None:
            self.last_others = others
            taken = int(others + 1.0 - self.busy_threshold)  # round up from busy_threshold of a core
            want = max(1, self.cores - taken)
            if want != self.threads:
                self.threads = want
                torch.set_num_threads(want)
        return self.threads
