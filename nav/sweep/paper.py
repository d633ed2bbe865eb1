"""``python -m nav.paper``: the paper's sweep (Table I, Table II, Fig. 4-5), idempotent and resumable.

    python -m nav.paper --budget-hours 2.5              # run what fits in 2.5 h, stop cleanly, run again later
    python -m nav.paper --jobs 2 --scenarios s1         # two 1-thread runs side by side (the measured sweep mode)
    python -m nav.paper --dry-run                       # the plan: each run's state and command
    python -m nav.paper --quick --out /tmp/smoke        # smoke budget (2 000 frames): the pipeline, not a result

One sweep is many hours on a small machine, longer than a machine may be kept, so every invocation picks up where the
last one stopped:

1. **train** each cell (approach x scenario x seed) into ``<out>/train/<approach>/<scenario>/seed<k>/``: skipped
   when its ``summary.json`` exists (training's own final evaluation, the paper's 100 trials with its simulator
   noise, is the Table I evaluation), resumed with ``resume=`` when ``checkpoints/last.pt`` exists, else started.
   Order: seed 0 of every cell first, then seeds 1, 2 of the four P-variants, then seeds 1, 2 of the rest; within a
   seed the paper's headline approaches first (PDSRL-P, PDDRL-P, PDSRL, PDDRL, then DDPG-P, SAC-P, DDPG, SAC); S1
   before S2-S4. A run that crashes leaves ``crashed.json``
   (exit code, log tail) and is not retried unless ``--retry-crashed``.
2. **evaluate**: the S3 models on ``extra`` (Table II: 3 trials per target as the paper, and 25) and the BBA on
   every scenario, into ``<out>/eval/<approach>/<scenario>/seed<k>[_t<trials>]/``; skipped when done.
3. **export** into ``--results`` (default ``results/``) what a reader needs and nothing heavy: per finished run
   ``summary.json``, ``metrics.csv``, ``config.yaml``, ``eval_final/{summary.json,trials.csv,trajectories.npz}``;
   every evaluation's files; the exported actor of seed 0 of every cell (``nav.export``); no replay buffers.
4. **report**: ``python -m nav.report <results> --out <results>/report``.

``--budget-hours H`` starts no training run that could not usefully begin before the deadline and, at the
deadline, sends SIGTERM to the runs in flight: each writes ``checkpoints/last.pt`` (with its replay) and exits,
to be resumed by the next invocation. ``--grace-minutes M`` lets a run finish past the deadline when its own pace
says it ends (final evaluation included) within M minutes of it; the others are stopped at the deadline as before,
and whatever still runs at deadline + M is stopped too. ``--jobs N`` runs N trainings side by side; each learner's threads follow the
load (``collector.learner_threads: auto``: 1 each with 2 jobs on 2 cores, which gets more runs per hour than one
2-thread run, README). Progress: cells done / total and an estimate of the time left from the measured seconds per frame.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

#: the paper's headline approaches first (the sweep's order within a seed)
LEARNED = ("pdsrl_p", "pddrl_p", "pdsrl", "pddrl", "ddpg_p", "sac_p", "ddpg", "sac")
SCENARIOS = ("s1", "s2", "s3", "s4")
EXTRA, EXTRA_FROM = "extra", "s3"  # Table II: models trained on S3 run on the extra scenario
TABLE2_TRIALS = (3, 25)  # trials per target: the paper's 12 trials, and the 100-trial protocol
#: --quick: a smoke test of the whole pipeline, not a result (2 000 frames cannot learn S2-S4).
QUICK_TRAIN = (
    "scenario.total_frames=2000",
    "collector.init_random_frames=400",
    "eval.every_frames=0",
    "eval.final_trials_per_target=1",
    "checkpoint.every_frames=0",
    "checkpoint.save_replay=false",
    "log_every_frames=400",
)
#: seconds per frame before any run of an approach has finished (1 thread, this repository's CPU)
PRIOR_S_PER_FRAME = {"ddpg": 0.015, "pddrl": 0.015, "sac": 0.03, "pdsrl": 0.045}
#: exit code of a training run stopped by SIGTERM (128 + 15): checkpointed, resumable
INTERRUPTED = 128 + signal.SIGTERM
#: no training run is started closer than this to the --budget-hours deadline (it would only start and stop)
START_MARGIN_S = 120.0
#: --grace-minutes: the time a run takes after its last frame (final evaluation, export, checkpoint), an upper bound
#: of what was measured here (8-10 s for 100 trials on S2; more on a loaded machine)
FINISH_S = 300.0


@dataclass(frozen=True)
class Cell:
    approach: str
    scenario: str
    seed: int

    def run_dir(self, out: Path) -> Path:
        return out / "train" / self.approach / self.scenario / f"seed{self.seed}"


def plan(approaches, scenarios, seeds) -> list[Cell]:
    """Every cell in run order: seed 0 of every cell, then the other seeds of the P-variants (the minimum for Table I:
    3 seeds of DDPG-P, SAC-P, PDDRL-P, PDSRL-P), then the other seeds of the rest; within each, seed, approach
    (headline first), scenario."""
    a_rank = {a: i for i, a in enumerate(LEARNED)}
    s_rank = {s: i for i, s in enumerate(SCENARIOS)}
    cells = [Cell(a, s, int(k)) for a in approaches for s in scenarios for k in seeds]
    first = min((int(k) for k in seeds), default=0)

    def tier(c: Cell) -> int:
        return 0 if c.seed == first else (1 if c.approach.endswith("_p") else 2)

    return sorted(cells, key=lambda c: (tier(c), c.seed, a_rank[c.approach], s_rank[c.scenario]))


def run_state(run: Path, retry_crashed: bool = False) -> str:
    """done | running (another process trains it now: ``nav.train`` holds its lock) | crashed | resume | new."""
    if (run / "summary.json").is_file():
        return "done"
    if is_locked(run):
        return "running"
    if (run / "crashed.json").is_file() and not retry_crashed:
        return "crashed"
    if (run / "checkpoints" / "last.pt").is_file():
        return "resume"
    return "new"


def train_command(cell: Cell, out: Path, *, resume: bool, threads: int | str = "auto", quick: bool = False, train_args=(),
                  python=sys.executable) -> list[str]:
    """The ``nav.train`` command of a cell. Table I is the paper setup's: ``setup=paper`` unless a train argument
    names another setup (the training default is ``setup=authors_fixed``)."""
    run = cell.run_dir(out)
    cmd = [python, "-m", "nav.train", f"agent={cell.approach}", f"scenario={cell.scenario}", f"seed={cell.seed}",
           f"hydra.run.dir={run}", f"collector.learner_threads={threads}", "progress=false"]
    if not any(str(a).startswith("setup=") for a in train_args):
        cmd.append("setup=paper")
    if resume:
        cmd.append(f"resume={run}")
    return cmd + list(QUICK_TRAIN if quick else ()) + list(train_args)


def eval_steps(out: Path, approaches, seeds, scenarios, *, quick=False, python=sys.executable):
    """(command, out_dir, needs) of the evaluations: Table II and the BBA. ``needs``: the training run that must be
    done first (None for the BBA)."""
    steps = []
    if EXTRA_FROM in scenarios:
        for a in approaches:
            for k in seeds:
                run = Cell(a, EXTRA_FROM, k).run_dir(out)
                for n in (1,) if quick else TABLE2_TRIALS:
                    ev = out / "eval" / a / EXTRA / f"seed{k}_t{n}"
                    steps.append(([python, "-m", "nav.evaluate", f"checkpoint={run}", f"scenario={EXTRA}",
                                   f"seed={k}", f"eval.trials_per_target={n}", f"out_dir={ev}"], ev, run))
    for s in [*scenarios, EXTRA]:
        for k in seeds:
            n = 1 if quick else 25
            ev = out / "eval" / "bba" / s / f"seed{k}"
            steps.append(([python, "-m", "nav.evaluate", "agent=bba", f"scenario={s}", f"seed={k}",
                           f"eval.trials_per_target={n}", f"out_dir={ev}"], ev, None))
    return steps


def is_locked(run: Path) -> bool:
    """True while a ``nav.train`` process holds ``run/.lock`` (``nav.train.RunLock``)."""
    from nav.train import RunLock

    return RunLock.held(run)


def seconds_per_frame(out: Path) -> dict[str, float]:
    """Measured wall seconds per frame by algorithm family, from the finished runs' summaries (1 / sps: the frames
    and time of the last segment of a resumed run, so a resume does not bias it)."""
    acc: dict[str, list[float]] = {}
    for p in (out / "train").glob("*/*/seed*/summary.json"):
        s = json.loads(p.read_text())
        if s.get("sps"):
            acc.setdefault(s["agent"].removesuffix("_p"), []).append(1.0 / s["sps"])
    return {**PRIOR_S_PER_FRAME, **{k: sum(v) / len(v) for k, v in acc.items()}}


def last_row(run: Path) -> dict[str, float]:
    """The run's last ``metrics.csv`` row (its numeric columns), or {} when it has none yet."""
    try:
        lines = (run / "metrics.csv").read_text().splitlines()
    except OSError:
        return {}
    if len(lines) < 2:
        return {}
    row = {}
    # strict=False: a row being written may still be short; its missing columns are simply absent
    for k, v in zip(lines[0].split(","), lines[-1].split(","), strict=False):
        with contextlib.suppress(ValueError):
            row[k] = float(v)
    return row


def _frames_left(row: dict[str, float], budget: int) -> int:
    frames = row.get("frames")
    return budget if frames is None else max(budget - int(frames), 0)


def frames_left(run: Path, budget: int) -> int:
    return _frames_left(last_row(run), budget)


def seconds_to_finish(run: Path, budget: int) -> float:
    """The time ``run`` needs to reach ``budget`` frames at the pace of its current segment (``sps`` of the last
    metrics row), plus :data:`FINISH_S`; infinite when it has not logged a row yet. Frames and sps come from one
    read of the row, so a row landing meanwhile cannot mix two rows."""
    row = last_row(run)
    sps = row.get("sps", 0.0)
    return _frames_left(row, budget) / sps + FINISH_S if sps > 0 else float("inf")


def budget_of(scenario: str, quick: bool, run: Path | None = None) -> int:
    """A run's total frames: its own resolved config's ``collector.total_frames`` once it has one (``setup=authors``
    trains twice the paper's frames), else the paper's budget."""
    total = run_total_frames(run) if run is not None else None
    if total is not None:
        return total
    return 2000 if quick else (30_000 if scenario == "s1" else 200_000)


def run_total_frames(run: Path) -> int | None:
    """``collector.total_frames`` of a run's ``.hydra/config.yaml``, resolved (Hydra stores it unresolved, e.g.
    ``${nav.frames_for_updates:...}`` under setup=authors); None without a readable one."""
    from omegaconf import OmegaConf

    import nav  # noqa: F401  (registers the config resolvers)

    try:
        return int(OmegaConf.to_container(OmegaConf.load(run / ".hydra" / "config.yaml"), resolve=True)
                   ["collector"]["total_frames"])
    except Exception:  # missing, unreadable or foreign: the caller falls back
        return None


class Jobs:
    """Training subprocesses, ``jobs`` at a time, each in its own process group (so a SIGTERM reaches it alone)."""

    def __init__(self, out: Path, jobs: int, deadline: float | None):
        self.out, self.jobs, self.deadline = out, max(1, jobs), deadline
        self.running: dict[Cell, tuple[subprocess.Popen, float, object]] = {}
        self.finished: dict[str, list[Cell]] = {"done": [], "crashed": [], "interrupted": [], "elsewhere": []}
        self.stopping: set[Cell] = set()  # SIGTERM sent: ending now is an interruption, whatever the exit code

    def start(self, cell: Cell, cmd: list[str]) -> None:
        run = cell.run_dir(self.out)
        run.mkdir(parents=True, exist_ok=True)
        (run / "crashed.json").unlink(missing_ok=True)
        log = open(run / "train.log", "a")
        log.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(cmd)}\n")
        log.flush()
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.running[cell] = (p, time.monotonic(), log)

    def poll(self) -> list[Cell]:
        ended = []
        for cell, (p, _, log) in list(self.running.items()):
            rc = p.poll()
            if rc is None:
                continue
            log.close()
            del self.running[cell]
            run = cell.run_dir(self.out)
            if rc == 0 and (run / "summary.json").is_file():
                self.finished["done"].append(cell)
            elif rc == INTERRUPTED or cell in self.stopping:
                self.finished["interrupted"].append(cell)
            elif is_locked(run):  # nav.train refused it: another sweep took the run since it was checked. Not a crash
                self.finished["elsewhere"].append(cell)
            else:
                tail = (run / "train.log").read_text()[-3000:]
                (run / "crashed.json").write_text(json.dumps({"exit_code": rc, "log_tail": tail}, indent=1))
                self.finished["crashed"].append(cell)
            ended.append(cell)
        return ended

    def stop_all(self, grace_s: float = 180.0, cells=None) -> None:
        """SIGTERM every run, or those in ``cells`` (each checkpoints and exits); SIGKILL what is left of them after
        ``grace_s``. A second SIGTERM meanwhile is ignored: this must finish, or the runs would outlive the sweep."""
        stop = set(self.running if cells is None else cells) & set(self.running)
        self.stopping |= stop
        previous = signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            for cell in stop:
                self.running[cell][0].send_signal(signal.SIGTERM)
            t0 = time.monotonic()
            while stop & set(self.running) and time.monotonic() - t0 < grace_s:
                self.poll()
                time.sleep(0.5)
            for cell in stop & set(self.running):
                p = self.running[cell][0]
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)
            self.poll()
        finally:
            signal.signal(signal.SIGTERM, previous)


def train_all(cells, out: Path, *, jobs: int, threads, deadline: float | None, quick: bool, train_args,
              retry_crashed: bool, evals=(), grace_s: float = 0.0) -> dict[str, list[Cell]]:
    """Train ``cells``, ``jobs`` at a time. A run that finishes has its evaluations in ``evals`` (those that need
    its model: Table II) run at once: its model lives only in this sweep directory, which a later machine lacks.
    At ``deadline`` the runs are stopped with checkpoints, except those that :func:`seconds_to_finish` says end
    by ``deadline + grace_s``: those go on (nothing new starts), and are stopped if they still run then."""
    states = {c: run_state(c.run_dir(out), retry_crashed) for c in cells}
    todo = [c for c in cells if states[c] in ("new", "resume")]  # "running": another sweep has it
    done0 = sum(s == "done" for s in states.values())
    pool = Jobs(out, jobs, deadline)
    spf = seconds_per_frame(out)
    bar = tqdm(total=len(cells), initial=done0, unit="run", desc="nav.paper train", dynamic_ncols=True)
    # The postfix (ETA) is redrawn each second on a terminal, every 5 minutes into a log file (a line a second there).
    redraw_s, last_draw = (1.0 if sys.stderr.isatty() else 300.0), 0.0
    graced = False  # the deadline's decision (which runs to stop, which to let finish) is taken once

    def eta() -> float:
        left = sum(frames_left(c.run_dir(out), budget_of(c.scenario, quick, c.run_dir(out)))
                   * spf[c.approach.removesuffix("_p")]
                   for c in todo + list(pool.running))
        return left / max(1, jobs)

    try:
        while todo or pool.running:
            now = time.time()
            if deadline is not None and now >= deadline + grace_s:
                if pool.running:
                    tqdm.write(f"[nav.paper] budget reached: stopping {len(pool.running)} run(s) with checkpoints")
                pool.stop_all()
                break
            if deadline is not None and now >= deadline and not graced:
                graced = True
                late = [c for c in pool.running
                        if now + seconds_to_finish(c.run_dir(out), budget_of(c.scenario, quick, c.run_dir(out)))
                        > deadline + grace_s]
                tqdm.write(f"[nav.paper] budget reached: stopping {len(late)} run(s) with checkpoints"
                           + (f", {len(pool.running) - len(late)} let finish within the {grace_s / 60:.0f} min grace"
                              if grace_s else ""))
                pool.stop_all(cells=late)
            while todo and len(pool.running) < pool.jobs and (deadline is None or deadline - now > START_MARGIN_S):
                cell = todo.pop(0)
                # checked again: another sweep on the same --out may have started, stopped, finished or crashed it
                # since the plan (started as "new" then, it was refused by the lock and recorded as crashed here)
                state = run_state(cell.run_dir(out), retry_crashed)
                if state not in ("new", "resume"):
                    tqdm.write(f"[nav.paper] skip   {cell.approach}/{cell.scenario}/seed{cell.seed}: {state} "
                               f"(another sweep)")
                    bar.update(state == "done")
                    continue
                resume = state == "resume"
                pool.start(cell, train_command(cell, out, resume=resume, threads=threads, quick=quick,
                                               train_args=train_args))
                tqdm.write(f"[nav.paper] {'resume' if resume else 'start '} {cell.approach}/{cell.scenario}/"
                           f"seed{cell.seed}")
            for cell in pool.poll():
                kind = next(k for k, v in pool.finished.items() if cell in v)
                tqdm.write(f"[nav.paper] {kind:<11} {cell.approach}/{cell.scenario}/seed{cell.seed}")
                if kind == "done":
                    bar.update(1)
                    spf = seconds_per_frame(out)
                    pool.finished.setdefault("eval_failed", []).extend(
                        evaluate_all([e for e in evals if e[2] == cell.run_dir(out)], 1))
            bar.set_postfix(running=len(pool.running), queued=len(todo), eta_h=f"{eta() / 3600:.1f}", refresh=False)
            if time.time() - last_draw >= redraw_s:
                bar.refresh()
                last_draw = time.time()
            if deadline is not None and not pool.running and todo and deadline - time.time() <= START_MARGIN_S:
                break
            time.sleep(1.0)
    except KeyboardInterrupt:
        tqdm.write("[nav.paper] interrupted: stopping the runs with checkpoints")
        pool.stop_all()
        pool.finished["stopped_by_signal"] = [True]
    finally:
        bar.close()
    pool.finished["not_started"] = todo
    pool.finished["crashed_before"] = [c for c in cells if states[c] == "crashed"]
    return pool.finished


def evaluate_all(steps, jobs: int) -> list[str]:
    """Run the evaluations whose out_dir has no summary.json and whose training run is done."""
    failed = []
    todo = [(cmd, ev) for cmd, ev, needs in steps
            if not (ev / "summary.json").is_file() and (needs is None or (needs / "summary.json").is_file())]
    for cmd, ev in tqdm(todo, desc="nav.paper evaluate", unit="eval", dynamic_ncols=True):
        ev.mkdir(parents=True, exist_ok=True)
        with open(ev.parent / f"{ev.name}.log", "w") as log:
            rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
        if rc != 0:
            failed.append(shlex.join(cmd))
    return failed


#: files of a finished training run copied into the results (small; no checkpoints, no replay)
RUN_FILES = ("summary.json", "metrics.csv", "evals.csv", "eval_final/summary.json", "eval_final/trials.csv",
             "eval_final/trajectories.npz", "eval_final_sample/summary.json", "eval_final_sample/trials.csv",
             # eval.final_both_actors (setup=authors): the final evaluation of the other actor
             *(f"eval_final_{v}/{f}" for v in ("online", "target", "best") for f in ("summary.json", "trials.csv")))
EVAL_FILES = ("summary.json", "trials.csv", "trajectories.npz")


def export_results(out: Path, results: Path, python=sys.executable) -> int:
    """Copy what a reader needs from ``out`` into ``results`` (layout kept); export seed 0's actor per cell."""
    n = 0
    for run in sorted((out / "train").glob("*/*/seed*")):
        dst = results / "train" / run.relative_to(out / "train")
        if (run / "crashed.json").is_file():
            dst.mkdir(parents=True, exist_ok=True)
            shutil.copy2(run / "crashed.json", dst / "crashed.json")
        if not (run / "summary.json").is_file():
            continue
        (dst / "crashed.json").unlink(missing_ok=True)  # an earlier crash of a run that has finished since
        for f in RUN_FILES:
            if (run / f).is_file():
                (dst / f).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(run / f, dst / f)
        if (run / ".hydra" / "config.yaml").is_file():
            shutil.copy2(run / ".hydra" / "config.yaml", dst / "config.yaml")
            (dst / ".hydra").mkdir(exist_ok=True)  # nav.report finds a training run by its .hydra/config.yaml
            shutil.copy2(run / ".hydra" / "config.yaml", dst / ".hydra" / "config.yaml")
        if run.name == "seed0" and not (dst / "export" / "actor.ts").is_file():
            if (run / "export" / "actor.ts").is_file():
                # a run taken back from results (adopt_results) has no checkpoint: its export came back with it
                shutil.copytree(run / "export", dst / "export", dirs_exist_ok=True)
            else:
                with open(run / "export.log", "w") as log:
                    rc = subprocess.call([python, "-m", "nav.export", f"checkpoint={run}", f"out={dst / 'export'}",
                                          "--no-torch-export"], stdout=log, stderr=subprocess.STDOUT)
                if rc != 0:
                    tqdm.write(f"[nav.paper] export of {run} failed (rc={rc}); see {run / 'export.log'}")
        n += 1
    for ev in sorted((out / "eval").glob("*/*/*")):
        if ev.is_dir() and (ev / "summary.json").is_file():
            dst = results / "eval" / ev.relative_to(out / "eval")
            dst.mkdir(parents=True, exist_ok=True)
            for f in EVAL_FILES:
                if (ev / f).is_file():
                    shutil.copy2(ev / f, dst / f)
    return n


def adopt_results(out: Path, results: Path) -> int:
    """A new machine has no sweep directory, but the repository has ``results/``: copy each exported finished run
    (and evaluation) back into ``out`` so it counts as done and is not trained again. Returns the runs adopted.
    Their models stay where they were made (only seed 0's exported actor is committed), which is why the
    evaluations that need a model (Table II) run in the invocation that finishes the training."""
    n = 0
    for summary in sorted((results / "train").glob("*/*/seed*/summary.json")):
        run = out / "train" / summary.parent.relative_to(results / "train")
        if not (run / "summary.json").is_file() and not is_locked(run):
            shutil.copytree(summary.parent, run, dirs_exist_ok=True)  # its export too: it has no checkpoint to export
            n += 1
    for summary in sorted((results / "eval").glob("*/*/*/summary.json")):
        ev = out / "eval" / summary.parent.relative_to(results / "eval")
        if not (ev / "summary.json").is_file():
            shutil.copytree(summary.parent, ev, dirs_exist_ok=True)
    return n


def restore_stash(cells, out: Path, stash: Path) -> list[Cell]:
    """Runs packed by an earlier machine (``nav.sweep.stash``) that this one lacks, unpacked into ``out``."""
    from nav.sweep.stash import restore_run, stash_dir

    return [c for c in cells if restore_run(stash_dir(stash, c.run_dir(out), out), c.run_dir(out))]


def update_stash(cells, out: Path, stash: Path, min_fraction: float = 0.0) -> tuple[int, int]:
    """Pack every run that stopped with a checkpoint and has trained at least ``min_fraction`` of its frames (a run
    stopped earlier is cheaper to start again than a 10-30 MB pack in the repository's history is to keep); drop
    the packs of runs that have finished since. Returns (runs packed, bytes).

    Two invocations on the same ``--out`` reach their deadline together and see the same stopped runs: each run is
    packed under its ``nav.train`` lock, so one invocation packs it and the other skips it (held, or its pack is
    already newer than the checkpoint) instead of both writing the same pack at once."""
    from nav.checkpoint import CheckpointError
    from nav.run_control import RunLock
    from nav.sweep.stash import pack_is_current, stash_dir, stash_run

    packed = size = 0
    for c in cells:
        run = c.run_dir(out)
        dst = stash_dir(stash, run, out)
        state = run_state(run)
        if state == "done" and dst.exists():
            shutil.rmtree(dst)
            for parent in dst.parents:  # and the <approach>/<scenario> folders it leaves empty
                if parent == stash or not parent.is_relative_to(stash) or any(parent.iterdir()):
                    break
                parent.rmdir()
        elif state == "resume" and run_progress(run) >= min_fraction:
            try:
                lock = RunLock(run)
            except CheckpointError:
                continue  # another invocation packs it (or trains it) right now
            try:
                if not (run / "summary.json").is_file() and not pack_is_current(run, dst):
                    size += stash_run(run, dst)
                    packed += 1
            finally:
                lock.release()
    return packed, size


def run_progress(run: Path) -> float:
    """The fraction of its ``collector.total_frames`` a run has trained: the last ``metrics.csv`` row's frames over
    its resolved total (1.0 when either is unreadable: such a run is packed, never lost)."""
    import csv

    total = run_total_frames(run)
    try:
        with open(run / "metrics.csv") as f:
            rows = list(csv.DictReader(f))
        return float(rows[-1]["frames"]) / total if rows and total else (0.0 if total else 1.0)
    except (OSError, KeyError, ValueError):
        return 1.0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m nav.paper", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="runs/paper", help="sweep directory with the full runs (default runs/paper)")
    ap.add_argument("--results", default="results", help="where the committed results go (default results/)")
    ap.add_argument("--quick", action="store_true", help="smoke budget: 2000 frames, 1 trial per target")
    ap.add_argument("--dry-run", action="store_true", help="print the plan (state and command of each step)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--approaches", nargs="+", default=list(LEARNED), choices=list(LEARNED))
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=list(SCENARIOS))
    ap.add_argument("--jobs", type=int, default=1, help="training runs side by side")
    ap.add_argument("--threads", default="auto",
                    help="collector.learner_threads of every run (default auto: follows the load, nav/threads.py)")
    ap.add_argument("--budget-hours", type=float, default=None, help="stop cleanly (checkpointed) after H hours")
    ap.add_argument("--grace-minutes", type=float, default=0.0,
                    help="at the --budget-hours deadline, let a run finish whose pace says it ends within M minutes")
    ap.add_argument("--skip-train", action="store_true", help="only evaluate, export and report")
    ap.add_argument("--retry-crashed", action="store_true", help="run again the runs that left crashed.json")
    ap.add_argument("--train-arg", action="append", default=[], help="extra Hydra override for every training run")
    ap.add_argument("--stash-min-fraction", type=float, default=0.1,
                    help="--stash packs a stopped run only once it has trained this fraction of its frames (default "
                         "0.1; 0 packs every stopped run)")
    ap.add_argument("--no-eval", action="store_true",
                    help="train and export only: no Table II or BBA evaluations (a study of training settings)")
    ap.add_argument("--stash", default=None,
                    help="pack runs stopped mid-way here at the end, restore them from here at the start (nav/stash.py):"
                         " a directory in the repository carries them to the next machine")
    args = ap.parse_args(argv)
    out, results = Path(args.out), Path(args.results)
    deadline = time.time() + 3600 * args.budget_hours if args.budget_hours else None
    threads = args.threads
    cells = plan(args.approaches, args.scenarios, args.seeds)
    evals = [] if args.no_eval else eval_steps(out, args.approaches, args.seeds, args.scenarios, quick=args.quick)
    if args.dry_run:
        from nav.sweep.stash import PACKED, stash_dir

        print(f"# train: {len(cells)} run(s)")
        for c in cells:
            st = run_state(c.run_dir(out), args.retry_crashed)
            rel = c.run_dir(out).relative_to(out / "train")
            if st == "new" and (results / "train" / rel / "summary.json").is_file():
                st = "done"  # adopted from the results when the sweep runs
            elif st == "new" and args.stash and (stash_dir(Path(args.stash), c.run_dir(out), out) / PACKED).is_file():
                st = "resume"  # restored from the stash when the sweep runs
            cmd = train_command(c, out, resume=st == "resume", threads=threads, quick=args.quick,
                                train_args=args.train_arg)
            print(f"[{st}] {shlex.join(cmd)}")
        print(f"# evaluate: {len(evals)} evaluation(s)")
        for cmd, ev, _ in evals:
            print(f"[{'done' if (ev / 'summary.json').is_file() else 'todo'}] {shlex.join(cmd)}")
        print(f"# report: {sys.executable} -m nav.report {results} --out {results / 'report'}")
        return 0
    adopted = adopt_results(out, results) if results.is_dir() else 0
    restored = restore_stash(cells, out, Path(args.stash)) if args.stash else []
    if adopted or restored:
        print(f"[nav.paper] {adopted} finished run(s) taken from {results}, {len(restored)} stopped run(s) restored "
              f"from {args.stash}: " + ", ".join(f"{c.approach}/{c.scenario}/seed{c.seed}" for c in restored))
    finished = {"done": [], "crashed": [], "interrupted": [], "not_started": [], "crashed_before": []}
    # SIGTERM (a scheduler, a machine shutting down) stops the sweep like Ctrl-C: every run checkpoints before it exits
    signal.signal(signal.SIGTERM, _raise_interrupt)
    if not args.skip_train:
        finished = train_all(cells, out, jobs=args.jobs, threads=threads, deadline=deadline, quick=args.quick,
                             train_args=args.train_arg, retry_crashed=args.retry_crashed, evals=evals,
                             grace_s=60 * args.grace_minutes)
    stopped = bool(finished.get("stopped_by_signal")) or (deadline is not None and time.time() >= deadline)
    # the evaluations of the runs that finished ran with them; stopping: export what finished, start nothing new
    failed = finished.get("eval_failed", []) + ([] if stopped else evaluate_all(evals, args.jobs))
    n = export_results(out, results)
    # the packs before the report: a machine shut down mid-way loses only what can be regenerated from results/
    if args.stash:
        packed, size = update_stash(cells, out, Path(args.stash), args.stash_min_fraction)
        print(f"[nav.paper] {packed} stopped run(s) packed into {args.stash} ({size / 1e6:.1f} MB)")
    # nothing finished yet (a first sweep stopped by its budget): no results, so no report, and not an error
    rep = (subprocess.call([sys.executable, "-m", "nav.report", str(results), "--out", str(results / "report")])
           if results.is_dir() else None)
    states = [run_state(c.run_dir(out)) for c in cells]  # the runs' state on disk now (--skip-train trains none)
    print(f"[nav.paper] {states.count('done')}/{len(cells)} training runs done ({len(finished['done'])} this time); "
          f"{states.count('resume')} stopped with checkpoints, {states.count('new')} not started, "
          f"{states.count('running')} running elsewhere, {states.count('crashed')} crashed (see crashed.json); "
          f"{len(failed)} evaluation(s) failed; {n} run(s) exported to {results}; "
          + ("no report (nothing exported yet)" if rep is None else f"report rc={rep}"))
    for cmd in failed:
        print(f"  failed: {cmd}")
    if finished.get("stopped_by_signal"):  # so that a caller (experiments.setup_study) stops too
        return INTERRUPTED
    return 0 if not (finished["crashed"] or failed or rep) else 1


if __name__ == "__main__":
    sys.exit(main())
