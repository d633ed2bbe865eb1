"""Parallel collection (paper: four agents feeding one replay) and the evaluation agent (the fifth).

``make_collector`` builds a torchrl ``MultiSyncCollector`` with ``collector.num_workers`` worker
processes, each stepping a batched ``NavEnv`` of ``collector.envs_per_worker`` robots. Workers are
seeded ``seed + i`` inside their own process (env goals and torch sampling), so runs are reproducible
and workers differ — the authors seeded only the parent process (docs/design.md §7).
"""

from __future__ import annotations

import multiprocessing
import os
import re
import threading
from functools import partial

import torch
from omegaconf import DictConfig
from torchrl.collectors import MultiSyncCollector
from torchrl.envs import Compose, InitTracker, RewardSum, TransformedEnv
from torchrl.weight_update import SharedMemWeightSyncScheme

from nav.collectors.guard import (
    WorkerError,
    check_workers,
    iterate,
    shutdown,
    shutdown_schemes,
    update_policy_weights,
    watch_parent,
)
from nav.envs.knobs import env_knobs  # re-exported: it lived here before nav.envs.knobs
from nav.evaluation.background import EvalAgent

__all__ = [
    "EvalAgent",
    "WorkerError",
    "check_workers",
    "env_knobs",
    "iterate",
    "make_collector",
    "make_train_env",
    "shutdown",
    "update_policy_weights",
]


def make_train_env(scenario: str, num_envs: int, seed: int, knobs: dict):
    """One worker's env: batched NavEnv + InitTracker (``is_init`` resets OU noise) + RewardSum.

    Runs inside the worker process (forked from the forkserver, or spawned), which is why it also seeds that
    process's torch RNG.
    """
    from nav.envs import make_env

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    env = make_env(scenario, num_envs=num_envs, device="cpu", seed=seed, **knobs)
    return TransformedEnv(env, Compose(InitTracker(), RewardSum()))


def _worker_env(env_factory, index: int, *args):
    """Build worker ``index``'s env with ``env_factory(*args)`` (runs in the worker). A failure is re-raised as
    WorkerError naming the worker: torchrl re-raises a worker's start-up error in the parent without its index."""
    try:
        return env_factory(*args)
    except Exception as e:
        raise WorkerError(f"collector worker {index} could not build its env: {type(e).__name__}: {e}",
                          worker=index) from e


#: What the forkserver imports once: every worker then forks with torch, torchrl and mujoco loaded, where a spawned
#: worker imports them again (about 5 CPU-seconds each). A 300-frame training with 2 workers measured 21 s with
#: spawn and 3.7 s with a warm forkserver on 2 busy cores (14 s for the first, which starts the server).
FORKSERVER_PRELOAD = ("torch", "torchrl", "nav.envs", "nav.collectors")
START_METHODS = ("forkserver", "spawn")


def check_start_method(method) -> str:
    """``collector.start_method``, refused in one line naming it unless it is one of :data:`START_METHODS`."""
    if method not in START_METHODS:
        raise ValueError(f"collector.start_method={method!r} must be one of {', '.join(START_METHODS)}")
    return method


def _set_start_method(method: str = "forkserver") -> None:
    """Make torchrl start the collector's workers with ``method`` (``collector.start_method``).

    torchrl has no per-collector setting: it takes the process's global start method
    (``torchrl._utils._get_default_mp_start_method``), and its import sets that to ``spawn``. So the global one is
    set here, before the workers start. ``forkserver`` preloads :data:`FORKSERVER_PRELOAD`; the workers seed
    themselves (:func:`make_train_env`), so a run is the same under either method. It also replaces joblib's "loky"
    inside a worker of Hydra's joblib launcher (``hydra/launcher=joblib_local``), whose queues and locks cannot be
    handed to the collector's workers: every run of such a sweep died with "A non-serializable object was passed to
    the collector workers". Where a platform has no forkserver, ``spawn``.
    """
    if check_start_method(method) not in multiprocessing.get_all_start_methods():
        method = "spawn"
    if method == "forkserver":
        multiprocessing.set_forkserver_preload(list(FORKSERVER_PRELOAD))
    if multiprocessing.get_start_method(allow_none=True) != method:
        multiprocessing.set_start_method(method, force=True)


def make_collector(cfg: DictConfig, policy, total_frames: int, seed: int, env_factory=None,
                   knobs: dict | None = None) -> MultiSyncCollector:
    """``MultiSyncCollector`` over ``num_workers`` batched envs; batches come back ``[workers, robots, T]``.

    ``env_factory(scenario, num_envs, seed, knobs)`` builds each worker's env (default ``make_train_env``; the
    fault tests pass faulty ones); it must be importable or cloudpickle-able, as it runs in the workers.
    Workers die with this process (``guard.watch_parent``). A worker that fails at start-up raises
    WorkerError here, after every worker is stopped and nothing is left that could hang the interpreter's exit.
    Iterate the result with ``guard.iterate`` and stop it with ``guard.shutdown`` (see ``nav.collectors.guard``).
    ``knobs``: the env knobs (``nav.envs.knobs.env_knobs(cfg)``, derived once by the caller; derived here if None).
    """
    c = cfg.collector
    workers, per_worker = int(c.num_workers), int(c.envs_per_worker)
    robots = workers * per_worker
    fpb = int(c.frames_per_batch)
    if workers < 1 or per_worker < 1:
        raise ValueError(f"collector.num_workers and collector.envs_per_worker must be >= 1, got {workers}, {per_worker}")
    if fpb % robots:
        raise ValueError(
            f"collector.frames_per_batch={fpb} must be a multiple of num_workers*envs_per_worker={robots}"
        )
    _set_start_method(str(c.get("start_method", "forkserver")))
    knobs = env_knobs(cfg) if knobs is None else knobs
    scenario = str(cfg.scenario.name)
    env_factory = make_train_env if env_factory is None else env_factory
    env_fns = [partial(_worker_env, env_factory, i, scenario, per_worker, seed + i, knobs) for i in range(workers)]
    # workers keep a private copy and see new weights only at update_policy_weights_(): never a
    # half-updated policy (docs/design.md §8), and runs are reproducible
    schemes = {"policy": SharedMemWeightSyncScheme(atomic=True)}
    # the kernel's parent-death signal follows the thread that starts the workers: only use it from the main one
    from_main = threading.current_thread() is threading.main_thread()
    children = set(multiprocessing.active_children())
    try:
        return MultiSyncCollector(
            env_fns,
            policy,
            frames_per_batch=fpb,
            total_frames=int(total_frames),
            init_random_frames=int(c.init_random_frames),
            device="cpu",
            cat_results="stack",
            # torchrl would leave this process max(1, threads - workers) torch threads (1 on 2 cores), but a sync
            # collector's workers sleep while the learner trains: measured 22 -> ~35 PDSRL updates/s here
            # auto / null: start with every core (nav.threads.AdaptiveThreads then follows the load)
            num_threads=(torch.get_num_threads() if c.get("learner_threads") in (None, "auto")
                         else int(c.learner_threads)),
            weight_sync_schemes=schemes,
            init_fn=partial(watch_parent, os.getpid(), from_main),
        )
    except BaseException as e:
        # torchrl stopped its workers on an Exception, not on KeyboardInterrupt/SystemExit: kill the ones this
        # call started, as multiprocessing's exit handler would otherwise wait for them forever
        for p in set(multiprocessing.active_children()) - children:
            p.kill()
            p.join(1.0)
        shutdown_schemes(schemes)  # else their __del__ hangs the interpreter's exit
        if isinstance(e, Exception) and not isinstance(e, WorkerError):
            err = _startup_error(e)
            if err is not None:
                raise err from e
        raise


def _startup_error(e: Exception) -> WorkerError | None:
    """torchrl's re-raise of a worker's start-up failure (``_run_processes``: the worker's exception class with
    its traceback appended, or "Worker <i> ..." when it died or its class is unknown) as WorkerError; None for
    an error of this process (a bad argument, an unpicklable policy)."""
    msg = str(e)
    m = re.match(r"Worker (\d+) ", msg)
    if m is None and "Worker traceback:" not in msg:
        return None
    who = f"collector worker {m.group(1)}" if m else "a collector worker"
    return WorkerError(f"{who} failed at start-up: {type(e).__name__}: {msg}")
