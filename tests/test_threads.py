"""nav.threads.AdaptiveThreads: fewer learner threads while other processes keep cores busy, all cores alone."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import psutil
import torch

from nav import threads as nt


def test_decision_follows_the_other_processes_load(monkeypatch):
    """Fake CPU accounting: others using 0, 0.8, 1.6 and 3 cores of 4 give 4, 3, 2 and 1 threads."""
    clock = {"t": 0.0, "sys": 0.0, "own": 0.0}
    monkeypatch.setattr(nt.time, "monotonic", lambda: clock["t"])
    monkeypatch.setattr(nt.AdaptiveThreads, "_system_busy_seconds", staticmethod(lambda: clock["sys"]))
    monkeypatch.setattr(nt, "_tree_cpu_seconds", lambda proc: clock["own"])
    prev = torch.get_num_threads()
    try:
        at = nt.AdaptiveThreads(every_s=5.0, cores=4)
        assert at.threads == 4
        for others, want in ((0.0, 4), (0.8, 3), (1.6, 2), (3.0, 1), (0.1, 4)):
            clock["t"] += 5.0
            clock["own"] += 5.0 * 1.0  # this run keeps one core busy itself: never counted
            clock["sys"] += 5.0 * (1.0 + others)
            assert at.tick() == want, (others, want)
            assert torch.get_num_threads() == want
        clock["t"] += 1.0  # within the window: no decision
        clock["sys"] += 3.0
        assert at.tick() == 4
    finally:
        torch.set_num_threads(prev)


def test_a_busy_neighbour_is_counted():
    """A real busy process beside us shows as about one more busy core than before it started (whatever else
    the machine runs), and the decision leaves it that core."""
    prev = torch.get_num_threads()
    try:
        at = nt.AdaptiveThreads(every_s=1.0, cores=2)
        time.sleep(1.2)
        before = at.others_busy_cores()
        # not our descendant (a child would count as ours, like the collector workers): sh starts it and exits
        code = "import time\nt = time.time()\nwhile time.time() - t < 20: pass"
        out = subprocess.run(["sh", "-c", f'"{sys.executable}" -c "{code}" >/dev/null 2>&1 & echo $!'],
                             capture_output=True, text=True, check=True)
        hog = psutil.Process(int(out.stdout.strip()))
        try:
            time.sleep(0.5)
            at.others_busy_cores()  # restart the window with the hog running
            time.sleep(1.5)
            assert at.tick() == 1
            # bounded by what the machine has: on a saturated one the hog only takes a share of busy cores
            capacity = os.cpu_count() or 1
            assert at.last_others >= min(before + 0.5, capacity - 1.0), (before, at.last_others)
        finally:
            hog.kill()
    finally:
        torch.set_num_threads(prev)
