"""Carry a sweep across machines: runs stopped mid-way, packed small enough to commit, restored on the next machine.

A sweep directory (``nav.paper --out``) lives outside the repository: its checkpoints hold replays. A new machine
starts without it, so a 200 000-frame run that needs more hours than one machine is kept would start over on every
new machine and never finish. ``nav.paper --stash DIR`` closes that gap:

* at the end of an invocation, every run that stopped with ``checkpoints/last.pt`` is packed into
  ``DIR/<approach>/<scenario>/seed<k>/``: its small files (``.hydra/``, ``metrics.csv``, ``logs/``, the periodic
  evaluations, ``train.log``; no ``.rrd``) and ``last.pt.xz``, the checkpoint with its replay cut to the rows written
  and the keys the losses read (``nav.replay.pack_replay_state``), lzma-compressed. A full 100 000-row replay and
  the PDSRL-P networks with their Adam state came to 22 MB (12 MB at 80 000 rows); the checkpoint in the run dir
  is about 30 MB.
* at the start, a run that is not in the sweep directory but is in ``DIR`` is restored there, and the sweep resumes
  it from the same frame, replay, optimiser state and RNG state as if the machine had not changed.
* a run that has finished is removed from ``DIR`` (its results are exported by then).

Why the next observations are stored as row references: each ``next.observation`` is some later row's
``observation`` (s_{t+k} of the same robot) except at an episode's end, where it is the terminal observation. The
pack stores, per row, the index of the ``observation`` row with the same bytes (-1 where none has) and only the
missing rows (``dedup_next_observation``; about 1 % of rows): exact, and with no assumption about the writer's row
layout. Measured on the S4 replay at 100 000 rows: the replay 17.0 -> 9.0 MB after lzma, the pack 21.6 -> 13.6 MB.
Why lzma on top: the rest still repeats itself (2.5x on a replay; zlib, what git would use, 1.2x). The packed
checkpoint carries its own checksum, and the restored one is checked again when written.
"""

from __future__ import annotations

import lzma
import os
import shutil
from collections import OrderedDict
from pathlib import Path

import torch

from nav.checkpoint import atomic_save, load_checkpoint
from nav.replay import pack_replay_state

PACKED = "last.pt.xz"
#: run-dir entries never copied: checkpoints (last.pt is packed separately), the pack itself (a restored run is not
#: given a copy), recordings, the lock, scratch
SKIP = {"checkpoints", PACKED, ".lock", "export.log"}
#: the packed replay's keys that stand for ``next.observation``: a row reference per row and the unreferenced rows
REF, MISSING = "next.observation@ref", "next.observation@missing"


def _flat_storage(ckpt: dict):
    replay = ckpt.get("replay") or {}
    return (replay.get("_storage") or {}).get("_storage")


def _with_storage(ckpt: dict, flat, items) -> dict:
    """``ckpt`` with its replay's flat storage replaced by ``items``, keeping ``flat``'s ``_metadata``
    (``TensorDict.load_state_dict`` reads it)."""
    new = OrderedDict(items)
    new._metadata = getattr(flat, "_metadata", None)
    st = {**ckpt["replay"]["_storage"], "_storage": new}
    return {**ckpt, "replay": {**ckpt["replay"], "_storage": st}}


def dedup_next_observation(ckpt: dict) -> dict:
    """``ckpt`` with its replay's ``next.observation`` replaced by references to equal ``observation`` rows (see the
    module docstring); ``restore_next_observation`` undoes it exactly. A checkpoint without a replay is returned."""
    flat = _flat_storage(ckpt)
    if not flat or "next.observation" not in flat:
        return ckpt
    obs, nxt = flat["observation"].contiguous().numpy(), flat["next.observation"].contiguous().numpy()
    rows = {obs[i].tobytes(): i for i in range(len(obs) - 1, -1, -1)}  # the first row of equal bytes wins
    ref = torch.tensor([rows.get(r.tobytes(), -1) for r in nxt], dtype=torch.int32)
    items = [(k, v) for k, v in flat.items() if k != "next.observation"]
    items += [(REF, ref), (MISSING, flat["next.observation"][ref < 0].clone())]
    return _with_storage(ckpt, flat, items)


def restore_next_observation(ckpt: dict) -> dict:
    """Undo ``dedup_next_observation`` (a pack written without it is returned as it is)."""
    flat = _flat_storage(ckpt)
    if not flat or REF not in flat:
        return ckpt
    ref, obs = flat[REF].long(), flat["observation"]
    nxt = obs[ref.clamp(min=0)].clone()
    nxt[ref < 0] = flat[MISSING]
    items = [(k, v) for k, v in flat.items() if k not in (REF, MISSING)] + [("next.observation", nxt)]
    return _with_storage(ckpt, flat, items)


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
    ckpt = dedup_next_observation(ckpt)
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


def pack_is_current(run: Path, dst: Path) -> bool:
    """Whether ``dst`` holds a pack written after ``run``'s checkpoint, i.e. of that checkpoint (packing it again would
    write the same bytes)."""
    pack, last = dst / PACKED, run / "checkpoints" / "last.pt"
    return pack.is_file() and last.is_file() and pack.stat().st_mtime >= last.stat().st_mtime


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
        ckpt = load_checkpoint(tmp)  # CheckpointError (naming the file) if the pack is damaged
        ckpt.pop("path", None)
        atomic_save(restore_next_observation(ckpt), last)
    finally:
        tmp.unlink(missing_ok=True)
    return True


def stash_dir(stash: Path, run: Path, out: Path) -> Path:
    """Where ``run`` (``<out>/train/<approach>/<scenario>/seed<k>``) is packed."""
    return stash / run.relative_to(out / "train")
