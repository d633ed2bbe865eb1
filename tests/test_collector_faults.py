"""Collector worker failures end the run quickly and cleanly (nav.collectors.guard), never hang it.

Each scenario runs this file as a child process (``python tests/test_collector_faults.py <mode>``, markers in
``$NAV_FAULT_DIR``) with a timeout, so a hang fails the test instead of hanging pytest; the child is killed with its whole process group
(its workers too) whatever happens. The faulty env factories below are module-level functions of the child's
``__main__``, which cloudpickle ships to the workers by value. Bounds are hang bounds, not speed
targets: before nav.collectors.guard a start-up failure hung the exit forever, a worker killed between batches
took 60 s to notice (the weight-sync acknowledgement wait) and a busy worker outlived its SIGTERMed parent.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
TINY = ["scenario=s1", "device=cpu", "logger=none", "progress=false", "agent=ddpg", "agent.hidden=[16,16]",
        "env.max_steps=40", "collector.num_workers=2", "collector.envs_per_worker=2",
        "collector.frames_per_batch=40", "collector.init_random_frames=0"]
FAULTY = 1  # the worker each faulty factory breaks (seed = worker index: the children use seed 0)
BOUND_S = 10.0  # a failure must surface within this (it took 60 s, or forever, before)
# at start-up torchrl first waits for the healthy worker to finish starting, then stops it: ~2 s idle, 5-7 s with
# both cores busy elsewhere
STARTUP_BOUND_S = 15.0


# ------------------------------------------------------------------ worker side (runs in the workers)
def _mark(name: str) -> None:
    Path(os.environ["NAV_FAULT_DIR"], name).write_text(repr(time.time()))


def raise_at_build(scenario, num_envs, seed, knobs):
    """Worker FAULTY's env cannot be built (a bad asset, a missing file)."""
    from nav.collectors import make_train_env

    if seed == FAULTY:
        _mark("raised")
        raise FileNotFoundError("injected: the scenario's mesh is missing")
    return make_train_env(scenario, num_envs, seed, knobs)


def _on_step(env, after: int, fault):
    """Call ``fault()`` from worker's env at its ``after``-th simulator step, through either step path."""
    sim, n = env.base_env.sim, [0]

    def wrap(f):
        def g(*a, **k):
            n[0] += 1
            if n[0] == after:
                fault()
            return f(*a, **k)
        return g

    sim.step, sim.step_and_reset = wrap(sim.step), wrap(sim.step_and_reset)
    return env


def raise_after_steps(scenario, num_envs, seed, knobs):
    """Worker FAULTY's env raises in its 15th step (mid-rollout, in the second batch)."""
    from nav.collectors import make_train_env

    env = make_train_env(scenario, num_envs, seed, knobs)

    def fault():
        _mark("raised")
        raise RuntimeError("injected: the simulator diverged")

    return _on_step(env, 15, fault) if seed == FAULTY else env


def hang_after_steps(scenario, num_envs, seed, knobs):
    """Worker FAULTY's env gets stuck in its 15th step (a long C call, a deadlock), its parent waiting on it."""
    from nav.collectors import make_train_env

    env = make_train_env(scenario, num_envs, seed, knobs)

    def fault():
        _mark("stuck")
        time.sleep(600)

    return _on_step(env, 15, fault) if seed == FAULTY else env


# ------------------------------------------------------------------ child process (the "training job")
class Const(torch.nn.Module):
    """A policy whose action is its parameter: shows that update_policy_weights really reached the workers.
    (Module level: torchrl pickles the policy for the workers with the standard pickler.)"""

    def __init__(self):
        super().__init__()
        self.p = torch.nn.Parameter(torch.zeros(2))

    def forward(self, obs):
        return obs[..., :2] * 0 + self.p


def _const_policy():
    from tensordict.nn import TensorDictModule

    return TensorDictModule(Const(), in_keys=["observation"], out_keys=["action"])


def _child(mode: str) -> None:
    from hydra import compose, initialize_config_dir
    from torchrl.data import Bounded

    from nav.agents import make_agent
    from nav.collectors import WorkerError, iterate, make_collector, shutdown, update_policy_weights

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=TINY)
    policy = make_agent(cfg, Bounded(-1.0, 1.0, shape=(2,))).policy_explore

    def report(**kw):
        print("RESULT " + json.dumps(kw), flush=True)

    if mode == "startup":
        try:
            make_collector(cfg, policy, total_frames=100_000, seed=0, env_factory=raise_at_build)
        except WorkerError as e:
            report(error="WorkerError", worker=e.worker, t=time.time(), message=str(e)[:2000])
            raise  # uncaught, as from nav.train: the interpreter must still exit
    elif mode == "sigterm":
        collector = make_collector(cfg, policy, total_frames=100_000, seed=0, env_factory=hang_after_steps)
        for _batch in iterate(collector):  # until SIGTERM, while worker FAULTY is stuck
            update_policy_weights(collector)
    else:  # "runtime": two collectors in one child (start-up costs ~10 s a child on 2 cores)
        for phase, factory in (("step", raise_after_steps), ("kill", None)):
            pol = _const_policy() if phase == "kill" else policy
            collector = make_collector(cfg, pol, total_frames=100_000, seed=0, env_factory=factory)
            pids = [p.pid for p in collector.procs]  # torchrl closes the Process objects it terminates
            try:
                for i, batch in enumerate(iterate(collector)):
                    if phase == "kill" and i == 0:
                        pol.module.p.data.fill_(0.5)
                    if phase == "kill" and i == 1:
                        report(phase=phase, weights_reached_workers=bool((batch["action"] == 0.5).all()))
                        os.kill(pids[FAULTY], signal.SIGKILL)  # the OOM killer strikes while the learner trains
                        _mark("killed")
                    update_policy_weights(collector)  # as nav.train does after each train phase
            except WorkerError as e:
                report(phase=phase, worker=e.worker, exitcode=e.exitcode, t=time.time(), message=str(e))
            finally:
                shutdown(collector, timeout_s=5.0)
                report(phase=phase, alive=[pid for pid in pids if _alive(pid)],
                       threads=[t.name for t in threading.enumerate() if not t.daemon and t is not threading.main_thread()])


def _alive(pid: int) -> bool:
    import psutil

    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


# ------------------------------------------------------------------ tests (pytest side)
class Child:
    """This file run as ``mode`` in its own process group; ``stop()`` kills the group (the workers with it)."""

    def __init__(self, mode: str, tmp_path: Path):
        self.dir = tmp_path
        env = {**os.environ, "OMP_NUM_THREADS": "1", "NAV_FAULT_DIR": str(tmp_path), "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen([sys.executable, __file__, mode], cwd=ROOT, env=env, start_new_session=True,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def wait(self, timeout: float) -> tuple[int, list[dict], str]:
        """(returncode, RESULT records, stderr); fails the test if the child is still running at ``timeout``."""
        try:
            out, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            out, err = self.proc.communicate()
            raise AssertionError(f"the child hung (> {timeout:.0f} s); stdout:\n{out}\nstderr:\n{err[-3000:]}") from None
        results = [json.loads(line[7:]) for line in out.splitlines() if line.startswith("RESULT ")]
        return self.proc.returncode, results, err

    def marker(self, name: str, timeout: float) -> float:
        path = self.dir / name
        deadline = time.monotonic() + timeout
        while not path.exists():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise AssertionError(f"no {name!r} from the workers; stderr:\n{self.proc.stderr.read()[-3000:]}")
            time.sleep(0.05)
        time.sleep(0.05)  # written, not just created
        return float(path.read_text())

    def stop(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _first(results: list[dict], key: str) -> dict:
    found = [r for r in results if key in r]
    assert found, f"no {key!r} in {results}"
    return found[0]


def test_worker_failing_at_startup_raises_and_the_process_exits(tmp_path):
    """Before: the worker's error printed, then the interpreter's exit hung forever (SharedMemWeightSyncScheme's
    __del__ at exit)."""
    child = Child("startup", tmp_path)
    try:
        code, results, err = child.wait(timeout=90)
    finally:
        child.stop()
    assert code == 1, err[-3000:]  # the uncaught WorkerError, and the process did exit
    r = _first(results, "error")
    assert r["error"] == "WorkerError" and r["worker"] == FAULTY, r
    assert "mesh is missing" in r["message"] and "FileNotFoundError" in r["message"]
    assert r["t"] - float((tmp_path / "raised").read_text()) < STARTUP_BOUND_S


@pytest.fixture(scope="module")
def runtime(tmp_path_factory):
    """One child, two collectors: worker FAULTY raises mid-rollout, then (second collector) is SIGKILLed."""
    tmp = tmp_path_factory.mktemp("runtime")
    child = Child("runtime", tmp)
    try:
        code, results, err = child.wait(timeout=120)
    finally:
        child.stop()
    assert code == 0, err[-3000:]
    return tmp, results, err


def _phase(results: list[dict], phase: str, key: str) -> dict:
    return _first([r for r in results if r.get("phase") == phase], key)


def test_worker_raising_mid_rollout_raises_worker_error(runtime):
    tmp, results, err = runtime
    r = _phase(results, "step", "worker")
    assert r["worker"] == FAULTY and r["exitcode"] == 1 and f"worker {FAULTY} exited with code 1" in r["message"]
    assert r["t"] - float((tmp / "raised").read_text()) < BOUND_S
    assert "simulator diverged" in err  # the worker's own traceback, which the WorkerError points to
    done = _phase(results, "step", "alive")
    assert done["alive"] == [] and done["threads"] == []  # no worker left, no thread to block the exit


def test_worker_killed_between_batches_raises_within_seconds(runtime):
    """Before: update_policy_weights_ waited 60 s for the dead worker's acknowledgement."""
    tmp, results, _ = runtime
    r = _phase(results, "kill", "worker")
    assert r["worker"] == FAULTY and r["exitcode"] == -signal.SIGKILL and "SIGKILL" in r["message"], r
    assert r["t"] - float((tmp / "killed").read_text()) < BOUND_S
    done = _phase(results, "kill", "alive")
    assert done["alive"] == [] and done["threads"] == []
    assert _phase(results, "kill", "weights_reached_workers")["weights_reached_workers"]  # the update still works


def _workers(proc):
    """The collector's worker processes: the forkserver's children (or the process's own, under spawn)."""
    out = []
    for c in proc.children():
        cmd = " ".join(c.cmdline())
        if "resource_tracker" not in cmd:
            out += c.children() if "forkserver" in cmd else [c]
    return out


def test_workers_die_with_a_sigtermed_parent(tmp_path):
    """SIGTERM (Slurm) kills the parent at once; its workers, one stuck in a step, must follow within seconds.
    Before: the stuck worker outlived its parent for as long as it stayed stuck."""
    import psutil

    child, workers = Child("sigterm", tmp_path), []
    try:
        child.marker("stuck", timeout=60)
        workers = _workers(psutil.Process(child.proc.pid))
        assert len(workers) == 2, workers
        os.kill(child.proc.pid, signal.SIGTERM)
        child.proc.wait(timeout=10)
        deadline = time.monotonic() + 5.0
        while any(_alive(w.pid) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [w.pid for w in workers if _alive(w.pid)], "workers outlived their parent by > 5 s"
    finally:
        child.stop()
        for w in workers:
            if _alive(w.pid):
                w.kill()


def test_a_worker_dies_with_the_process_that_made_it_not_only_with_its_parent():
    """Under the forkserver a worker's parent is the server, not the trainer: watch_parent also polls the trainer's
    pid. Here the "trainer" is a sleeper that is not the worker's parent; when it dies, the worker follows."""
    trainer = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    code = ("import sys, time; from nav.collectors.guard import watch_parent; "
            f"watch_parent({trainer.pid}, pdeathsig=False, poll_s=0.05); print('ready', flush=True); time.sleep(60)")
    worker = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert worker.stdout.readline().strip() == "ready"
        time.sleep(0.3)
        assert worker.poll() is None  # the trainer is alive: the worker stays
        trainer.kill()
        trainer.wait()
        worker.wait(timeout=5)
        assert worker.returncode == -signal.SIGKILL
    finally:
        for proc in (trainer, worker):
            if proc.poll() is None:
                proc.kill()


if __name__ == "__main__":
    _child(sys.argv[1])
