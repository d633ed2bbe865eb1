"""Carry a sweep across machines: runs stopped mid-way, packed small enough to commit, restored on the next machine.

A sweep directory (``nav.paper --out``) lives outside the repository: its checkpoints hold replays. A new machine
starts without it, so a 200 000-frame run that needs more hours than one session has would start over in every
session and never finish. ``nav.paper --stash DIR`` closes that gap:

* at the end of an invocation, every run that stopped with ``checkpoints/last.pt`` is packed into
  ``DIR/<approach>/<scenario>/seed<k>/``: its small files (``.hydra/``, ``metrics.csv``, ``logs/``, the periodic
  evaluations, ``train.log``; no ``.rrd``) and ``last.pt.xz``, the checkpoint with its replay cut to the rows written
  and the keys the losses read (``nav.replay.pack_replay_state``), lzma-compressed. A full 100 000-row replay and
  the PDSRL-P networks with their Adam state came to 22 MB (12 MB at 80 000 rows); the checkpoint in the run dir
  is about 30 MB.
* at the start, a run that is not in the sweep directory but is in ``DIR`` is restored there, and the sweep resumes
  it from the same frame, replay, optimiser state and RNG state as if the machine had not changed.
* a run that has finished is removed from ``DIR`` (its results are exported by then).

Why lzma: the replay's ``next.observation`` rows repeat its ``observation`` rows a few rows later, which a long
match window finds (2.5x on a replay; zlib, what git would use, 1.2x). The checksummed checkpoint file is packed
byte for byte, so ``nav.checkpoint.load_checkpoint`` still verifies the restored file.
"""

from __future__ import annotations

import lzma
import os
import shutil
from pathlib import Path

from nav.checkpoint import atomic_save, load_checkpoint
from nav.replay import pack_replay_state

PACKED = "last.pt.xz"
#: run-dir entries never packed: checkpoints (last.pt is packed separately), recordings, the lock, scratch
SKIP = {"checkpoints", ".lock", "export.log"}


def _copy_small(src: Path, dst: Path) -> None:
    for p in sorted(src.rglob("*")):
        rel = p.relative_to(src)
        if rel.parts[0] in SKIP or p.suffix == ".rrd" or not p.is_file():
            continue
        (dst / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(p, dst / rel)


def stash_run(run: Path, dst: Path) -> int:
    """Pack ``run`` (which has ``checkpoints/last.pt``) into ``dst``, replacing what was there; returns the bytes
    written. Built next to ``dst`` and renamed into place, so an interruption leaves the previous pack whole."""
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    ckpt.pop("path", None)
    if ckpt.get("replay") is not None:
        ckpt["replay"] = pack_replay_state(ckpt["replay"])  # a checkpoint from before the writer trimmed its keys
    new = dst.with_name(dst.name + ".new")
    shutil.rmtree(new, ignore_errors=True)
    new.mkdir(parents=True)
    _copy_small(run, new)
    tmp = atomic_save(ckpt, new / "last.pt")
    with open(new / PACKED, "wb") as f:
        f.write(lzma.compress(tmp.read_bytes(), preset=6))
        f.flush()
        os.fsync(f.fileno())
    tmp.unlink()
    old = dst.with_name(dst.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if dst.exists():
        dst.rename(old)
    new.rename(dst)
    shutil.rmtree(old, ignore_errors=True)
    return sum(p.stat().st_size for p in dst.rglob("*") if p.is_file())


def restore_run(src: Path, run: Path) -> bool:
    """Unpack ``src`` into ``run`` when ``run`` has neither a result nor a checkpoint of its own (a run on this
    machine is never overwritten by an older pack). Returns whether it restored. The checkpoint is written
    atomically and verified (its checksum) before the run is considered restorable."""
    if not (src / PACKED).is_file() or (run / "summary.json").is_file() or (run / "checkpoints" / "last.pt").is_file():
        return False
    run.mkdir(parents=True, exist_ok=True)
    _copy_small(src, run)
    last = run / "checkpoints" / "last.pt"
    last.parent.mkdir(parents=True, exist_ok=True)
    tmp = last.with_name(".last.pt.restore")
    try:
        tmp.write_bytes(lzma.decompress((src / PACKED).read_bytes()))
        load_checkpoint(tmp)  # CheckpointError (naming the file) if the pack is damaged
        os.replace(tmp, last)
    finally:
        tmp.unlink(missing_ok=True)
    return True


def stash_dir(stash: Path, run: Path, out: Path) -> Path:
    """Where ``run`` (``<out>/train/<approach>/<scenario>/seed<k>``) is packed."""
    return stash / run.relative_to(out / "train")
