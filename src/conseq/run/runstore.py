"""A run that trains in local scratch and is kept in storage (:mod:`conseq.run.storage`).

A worker of a study whose storage it does not write in place trains each run in a scratch
directory of its own and copies the run to storage after every checkpoint and at its end
(:class:`RunPusher`); a job that starts, or that Ray retries on any node, first pulls the run from
storage (:func:`pull_run`) and resumes it from its last checkpoint there. Training resumes bit for
bit (see :mod:`conseq.run.train`), so the run ends exactly as an uninterrupted one.

The copy in storage is consistent at every moment: each file is written atomically, the
checkpoint after the logs it was saved with, and ``status.json`` last, so a reader that sees
``finished`` sees the finished run's every file. The files of a checkpoint's moment that are
newer than the checkpoint in storage (a push cut off midway) are harmless: a resumed run rewrites
its logs from the checkpoint, which holds them.
"""

from __future__ import annotations

from pathlib import Path

from conseq.run.ownership import LOCK_NAME
from conseq.run.rundir import RunDir
from conseq.run.storage import Storage

#: Written after the others, in this order: the checkpoint after the logs it goes with, the final
#: policy after it, the status (which says "finished") last.
_LAST = ("checkpoint.pt", "policy.pt", "status.json")


def local_files(root: Path) -> list[str]:
    """The run's files under ``root`` (relative, POSIX), in the order they are pushed."""
    from conseq.run.storage import hidden

    names = [
        p.relative_to(root).as_posix()
        for p in sorted(Path(root).rglob("*"))
        if p.is_file() and not any(hidden(part) for part in p.relative_to(root).parts)
    ]
    order = {name: i for i, name in enumerate(_LAST)}
    return sorted(names, key=lambda n: order.get(n, -1))


class RunPusher:
    """Copies a run directory's new and changed files to ``store`` (a :attr:`Trainer.on_save`)."""

    def __init__(self, store: Storage) -> None:
        self.store = store
        self._pushed: dict[str, tuple[int, int]] = {}

    def __call__(self, run: RunDir) -> None:
        for name in local_files(run.root):
            stat = (run.root / name).stat()
            key = (stat.st_size, stat.st_mtime_ns)
            if self._pushed.get(name) != key:
                self.store.upload(run.root / name, name)
                self._pushed[name] = key


def pull_run(store: Storage, scratch: Path) -> str | None:
    """Copy the run kept in ``store`` (if any) into the empty local directory ``scratch``; returns
    its state ('running', 'finished') or None where storage holds no run."""
    run = RunDir(scratch)
    if not store.is_file("status.json"):
        return None
    run.root.mkdir(parents=True, exist_ok=True)
    (run.root / "status.json").write_bytes(store.read_bytes("status.json"))
    state = run.status()
    if state == "finished":
        return state
    store.download("", run.root, skip=("status.json", LOCK_NAME))
    return state
