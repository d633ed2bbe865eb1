"""Fail fast, never hang: worker-failure detection and a bounded shutdown for the torchrl collector.

How torchrl 0.15's ``MultiSyncCollector`` fails (read in ``torchrl/collectors/_multi_base.py``, ``_multi_sync.py``,
``_runner.py`` and ``torchrl/weight_update/_shared.py``), and what this module does about each:

* Start-up: the parent waits for each worker's ``"instantiated"`` on its control pipe; a worker whose env
  factory or first reset raises sends the exception instead, and the constructor shuts the workers down and
  re-raises it. The error is clear, but the process then never exits: the ``SharedMemWeightSyncScheme`` is
  only ever shut down by its ``__del__``, which, run at interpreter exit, makes the first ``Queue.put`` on its
  instruction queues start a feeder thread that can no longer start, and waits for it forever.
  ``make_collector`` and :func:`shutdown` shut the scheme down while the interpreter still runs.
* Rollout: a worker that raises or is killed just exits. The batch iterator notices within ~1 s (it checks
  ``is_alive`` between 1-s ``queue_out.get`` timeouts) and raises a generic RuntimeError; :func:`iterate`
  turns it into :class:`WorkerError` naming the worker and its exit code.
* Weight sync: ``update_policy_weights_`` (``atomic=True``) waits up to ``WEIGHT_SYNC_TIMEOUT`` (60 s) for
  each worker's acknowledgement without checking that the worker still lives: the ~60 s it takes to notice a
  dead worker. :func:`update_policy_weights` runs it in a helper thread and polls the workers meanwhile.
* Parent death: workers only notice on their next control-pipe poll, and not at all while they are busy
  (a slow env build or step). :func:`watch_parent` (the workers' ``init_fn``) kills a worker as soon as its
  parent is gone.
* ``shutdown``: torchrl's own is bounded (close message, join, terminate, kill); :func:`shutdown` adds a
  kill of whatever survives and the scheme shutdown above.

Only public objects are used, except where a comment names the torchrl attribute and why.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Iterator

__all__ = [
    "WorkerError",
    "check_workers",
    "iterate",
    "shutdown",
    "shutdown_schemes",
    "update_policy_weights",
    "watch_parent",
    "worker_failure",
]

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


class WorkerError(RuntimeError):
    """A collector worker process died or failed; ``worker`` is its index, ``exitcode`` its exit code.

    Either may be None when unknown (a start-up error torchrl re-raised without the index, a process torchrl
    had already closed). Fatal for the collector: shut it down (:func:`shutdown`) and stop or restart the run.
    """

    def __init__(self, message: str, worker: int | None = None, exitcode: int | None = None):
        super().__init__(message)
        if worker is None:  # the message crossed a process boundary as text (torchrl re-raises worker errors)
            m = re.search(r"collector worker (\d+)", message)
            worker = int(m.group(1)) if m else None
        self.worker = worker
        self.exitcode = exitcode


# ----------------------------------------------------------------------------------------------- parent side
def _procs(collector) -> list:
    # torchrl: ``MultiCollector.procs`` (collectors/_multi_base.py, ``_run_processes``) is the list of worker
    # ``multiprocessing.Process`` objects, in worker order; the only handle on the workers' liveness.
    return list(getattr(collector, "procs", None) or ())


def _state(proc) -> tuple[bool, bool, int | None]:
    """(alive, closed, exitcode). torchrl ``close()``s the healthy workers it terminates after a failure."""
    try:
        if proc.is_alive():
            return True, False, None
        return False, False, proc.exitcode
    except ValueError:  # "process object is closed"
        return False, True, None


def worker_failure(collector) -> tuple[int, int | None] | None:
    """``(index, exitcode)`` of a worker that is no longer running (a non-zero exit first), else None.

    Any exit counts, code 0 included: until :func:`shutdown`, a worker only exits on a failure. Workers torchrl
    closed itself (the healthy ones it terminates once another failed) are skipped, so the one that failed is
    named; when every dead worker is closed the index is unknown (-1).
    """
    closed, dead = False, []
    for i, p in enumerate(_procs(collector)):
        alive, was_closed, code = _state(p)
        if was_closed:
            closed = True
        elif not alive:
            dead.append((i, code))
    # a failed worker exits non-zero; a healthy one torchrl stopped after the failure (not always closed, under
    # load) exits 0: name the failed one
    for i, code in dead:
        if code != 0:
            return i, code
    if dead:
        return dead[0]
    return (-1, None) if closed else None


def _describe(index: int, code: int | None) -> str:
    who = f"collector worker {index}" if index >= 0 else "a collector worker"
    if code is None:
        return f"{who} is no longer running (exit status unknown)"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        hint = " (the kernel's out-of-memory killer sends SIGKILL)" if -code == signal.SIGKILL else ""
        return f"{who} was killed by {name}{hint}"
    return f"{who} exited with code {code}" + (" (its traceback is printed above)" if code else "")


def _error(collector, cause: BaseException | None = None) -> WorkerError | None:
    failed = worker_failure(collector)
    if failed is None:
        return None
    index, code = failed
    if index < 0 and cause is not None:  # torchrl names it: "At least one process failed: worker 1 (exit code -9)"
        m = re.search(r"worker (\d+) \(exit code (-?\d+)\)", str(cause))
        if m:
            index, code = int(m.group(1)), int(m.group(2))
    return WorkerError(_describe(index, code), worker=index if index >= 0 else None, exitcode=code)


def check_workers(collector) -> None:
    """Raise :class:`WorkerError` if a worker is no longer running. Costs one ``waitpid`` per worker: cheap
    enough to call inside a long training phase, where nothing else would notice a dead worker."""
    err = _error(collector)
    if err is not None:
        raise err


def _attribute(collector, cause: BaseException, poll_s: float, grace_s: float = 2.0) -> WorkerError | None:
    """The WorkerError behind ``cause`` (raised by torchrl), if a worker died. A broken pipe can be seen just
    before the dead worker can be reaped, hence the short grace."""
    deadline = time.monotonic() + grace_s
    while True:
        err = _error(collector, cause)
        if err is not None or time.monotonic() >= deadline:
            return err
        time.sleep(min(poll_s, 0.1))


def iterate(collector, poll_s: float = 0.5) -> Iterator:
    """Batches of ``iter(collector)``, but a worker that dies or fails raises :class:`WorkerError`.

    Checked before each batch (a worker killed while the learner trained) and while waiting for one (torchrl's
    own check every ~1 s there, turned into WorkerError naming the worker). ``poll_s`` paces the short wait for
    a dying worker to be reaped when torchrl reports the failure first (e.g. as a broken pipe).
    """
    it = iter(collector)
    while True:
        check_workers(collector)
        try:
            batch = next(it)
        except StopIteration:
            return
        except WorkerError:
            raise
        except Exception as e:
            err = _attribute(collector, e, poll_s)
            if err is None:
                raise
            raise err from e
        yield batch


def update_policy_weights(collector, *args, poll_s: float = 0.5, **kwargs):
    """``collector.update_policy_weights_(*args, **kwargs)`` that raises :class:`WorkerError` within ~``poll_s``
    of a worker dying, instead of waiting 60 s for that worker's acknowledgement.

    The update runs in a daemon helper thread while this thread polls the workers (the learner waits for the
    update anyway, so nothing runs concurrently with it). On a failure the helper is left blocked on the dead
    worker's acknowledgement; being a daemon, it does not delay the interpreter's exit.
    """
    check_workers(collector)
    box: dict = {}

    def run():
        try:
            box["result"] = collector.update_policy_weights_(*args, **kwargs)
        except BaseException as e:  # re-raised in the caller's thread
            box["error"] = e

    t = threading.Thread(target=run, name="nav-weight-sync", daemon=True)
    t.start()
    while True:
        t.join(poll_s)
        if not t.is_alive():
            break
        check_workers(collector)
    if "error" in box:
        err = _attribute(collector, box["error"], poll_s) if isinstance(box["error"], Exception) else None
        if err is not None:
            raise err from box["error"]
        raise box["error"]
    return box.get("result")


def _bounded(fn, timeout_s: float, name: str) -> bool:
    """Run ``fn`` in a daemon thread for at most ``timeout_s``; True if it finished (errors are swallowed:
    this is clean-up, it must not mask the error that led to it)."""
    def run():
        with contextlib.suppress(BaseException):
            fn()

    t = threading.Thread(target=run, name=name, daemon=True)
    t.start()
    t.join(max(timeout_s, 0.0))
    return not t.is_alive()


def shutdown_schemes(schemes, timeout_s: float = 2.0) -> None:
    """Shut weight-sync schemes down now, while the interpreter can still start threads.

    torchrl leaves this to ``WeightSyncScheme.__del__``; at interpreter exit that ``__del__``'s first
    ``Queue.put`` waits forever for a feeder thread that can no longer start (the start-up hang). Idempotent
    (the scheme then skips its ``__del__`` work) and bounded: it joins queue feeder threads.
    """
    schemes = list((schemes or {}).values()) if isinstance(schemes, dict) else list(schemes or ())
    if schemes:
        _bounded(lambda: [s.shutdown() for s in schemes], timeout_s, "nav-scheme-shutdown")


def shutdown(collector, timeout_s: float = 5.0) -> None:
    """Shut the collector down in at most ~``timeout_s``, whatever state its workers are in; idempotent.

    torchrl's shutdown (``"close"`` to each worker, join, terminate, kill; bounded) gets 60 % of the time, then
    any worker still alive is SIGKILLed and reaped, then the weight-sync schemes are shut down
    (:func:`shutdown_schemes`). Afterwards no worker is alive (``multiprocessing``'s exit handler joins live
    children, another way to hang at exit) and no thread of ours can block the interpreter's exit.
    """
    start = time.monotonic()

    def left(frac: float = 1.0) -> float:
        return max(timeout_s * frac - (time.monotonic() - start), 0.0)

    with contextlib.suppress(Exception):
        try:
            collector.shutdown(timeout=left(0.6), raise_on_error=False)
        except TypeError:  # a collector whose shutdown takes no such arguments
            collector.shutdown()
    procs = []
    for p in _procs(collector):
        alive, _, _ = _state(p)
        if alive:
            with contextlib.suppress(Exception):
                p.kill()
            procs.append(p)
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(timeout=left(0.85))
    # torchrl: the weight-sync schemes passed as ``weight_sync_schemes=`` are kept as
    # ``MultiCollector._weight_sync_schemes`` (collectors/_multi_base.py, ``_setup_multi_weight_sync``) and never
    # shut down by ``collector.shutdown()``; see shutdown_schemes for why they must be, here.
    shutdown_schemes(getattr(collector, "_weight_sync_schemes", None), timeout_s=left())


# ----------------------------------------------------------------------------------------------- worker side
def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # PermissionError: alive, another user's
    except ProcessLookupError:
        return True
    except PermissionError:
        pass
    return False


def _watch_loop(ppid: int, parent_pid: int, poll_s: float) -> None:
    while True:
        time.sleep(poll_s)
        # re-parented (the parent is gone), or the process that made the collector is gone (a forkserver's
        # worker has the forkserver for its parent, which outlives the trainer until it reads EOF)
        if os.getppid() != ppid or (parent_pid != ppid and _gone(parent_pid)):
            _die()


def watch_parent(parent_pid: int, pdeathsig: bool = True, poll_s: float = 0.5) -> None:
    """Worker start-up hook (the collector's ``init_fn``): die, at once, when the parent process dies.

    A worker only notices its parent's death at its next control-pipe poll, so a worker busy building or
    stepping its env outlived a SIGTERMed (Slurm) or crashed parent by as long as that took. Two layers:
    ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` (Linux; the kernel kills the worker with the parent, even one stuck in
    C code) and a daemon thread polling ``getppid()`` and ``parent_pid`` every ``poll_s`` (other platforms; and it
    covers a parent that died before the prctl). PDEATHSIG fires when the *thread* that started the worker ends, so
    the parent passes ``pdeathsig=False`` unless it starts workers from its main thread. Under ``forkserver`` the
    worker's parent is the server, which exits when the process that made the collector does.
    """
    # Ctrl-C in a terminal reaches the whole process group, and a scheduler's SIGTERM (scancel, systemd) every
    # process of the job: the parent stops the run (checkpoint, then shutdown), so a worker must not die of them
    # mid-batch (nav.train.StopSignal). It still dies with its parent (below) and on shutdown (SIGKILL).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if pdeathsig and sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    ppid = os.getppid()
    if ppid != parent_pid and _gone(parent_pid):  # not our parent (a forkserver, a launcher in between): is it gone?
        _die()
    threading.Thread(target=_watch_loop, args=(ppid, parent_pid, poll_s), name="nav-parent-watch", daemon=True).start()
