"""One writer per directory: a run directory (or a study directory) has an owner while it is written.

The owner is the file ``<dir>/owner.json``, created atomically (written beside it, then hard-linked
into place, which fails if it exists) before anything else is written and removed when the writer
ends: normally, by an exception, KeyboardInterrupt or SIGTERM/SIGHUP (turned into SystemExit while
the lock is held). It records who writes::

    {"host": "box", "pid": 4242, "since": "2025-05-01T12:00:00+02:00", "command": "conseq train",
     "process_start": 123456, "boot_id": "…", "pid_namespace": "pid:[4026531836]", "token": "…"}

``process_start`` (the process's start time in clock ticks since boot, from ``/proc/<pid>/stat``),
``boot_id`` and ``pid_namespace`` are null where the system does not tell them. A second writer
reads the record:

- on this host, a process that is gone (no such pid, a zombie, a pid reused by a process that
  started at another time, or a host rebooted since) left a stale lock, which is taken over (one
  line on stderr says so);
- a live process on this host owns the directory: :class:`Owned`, naming it (``--force`` does not
  break it either);
- another host (or another pid namespace: a container sharing the host's name) cannot be checked
  from here: :class:`Owned`, naming the host and the file to remove once no process there writes
  the directory.

A study in storage that is not a local directory (S3, GCS, HDFS) has the same lock file, written
without an exclusive create, which those stores do not offer here (:func:`own_stored`).
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import signal
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from conseq.run.storage import LOCK_NAME, join

if TYPE_CHECKING:
    from conseq.run.storage import Storage

#: Held for an instant while a stale lock is replaced (so that two processes cannot both take it
#: over); one older than this [s] was left by a process killed in that instant.
_TAKEOVER_STALE_S = 10.0


class Owned(Exception):
    """The directory is being written by another process (or by one that cannot be checked)."""


@dataclass(frozen=True)
class Owner:
    """The record in a lock file."""

    host: str
    pid: int
    since: str
    command: str
    process_start: int | None = None
    boot_id: str | None = None
    #: The process-id namespace (``/proc/self/ns/pid``): a container sharing the host's name
    #: numbers its processes apart, so its pids cannot be checked from outside it.
    pid_namespace: str | None = None
    token: str = ""

    @classmethod
    def this_process(cls, command: str) -> Owner:
        """The record of this process, now (with a fresh token)."""
        pid = os.getpid()
        return cls(
            host=socket.gethostname(),
            pid=pid,
            since=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            command=command,
            process_start=_process_start(pid),
            boot_id=_boot_id(),
            pid_namespace=_pid_namespace(),
            token=uuid.uuid4().hex,
        )

    def to_json(self) -> bytes:
        """The lock file's contents."""
        return (json.dumps(asdict(self), indent=2, sort_keys=True) + "\n").encode()

    def describe(self) -> str:
        return f"pid {self.pid} on host {self.host!r} ({self.command}, since {self.since})"


def lock_path(directory: Path) -> Path:
    return Path(directory) / LOCK_NAME


def owner(directory: Path) -> Owner | None:
    """The record of ``directory``'s lock, None where it has none (Owned if it is unreadable)."""
    record, _ = _read(lock_path(directory))
    return record


def check(directory: Path) -> None:
    """Raise :class:`Owned` where a live (or uncheckable) process owns ``directory``; return where
    it has no owner or a stale one. Reads only: nothing is written."""
    record, _ = _read(lock_path(directory))
    if record is not None:
        _refuse_unless_stale(Path(directory), record)


@contextlib.contextmanager
def own(
    directory: Path, command: str = "conseq", log: Callable[[str], None] | None = None
) -> Iterator[Owner]:
    """Own ``directory`` (created if missing) for the ``with`` block: :class:`Owned` if another
    process does; a stale lock is taken over, saying so through ``log`` (default: stderr)."""
    directory = Path(directory)
    with _exit_on_termination():
        me = _acquire(directory, command, log or _stderr)
        try:
            yield me
        finally:
            _release(lock_path(directory), me)


#: How long [s] a writer waits between writing its lock into storage and reading it back.
STORED_SETTLE_S = 1.0


def check_stored(store: Storage) -> None:
    """:func:`check` for a directory in storage: a local one's own, an object store's below."""
    if store.local is not None:
        return check(store.local)
    record = _read_stored(store)
    if record is not None:
        _refuse_unless_stale(store.location, record, join(store.location, LOCK_NAME))


@contextlib.contextmanager
def own_stored(
    store: Storage, command: str = "conseq", log: Callable[[str], None] | None = None
) -> Iterator[Owner]:
    """:func:`own` for a directory in storage. A local (or mounted) one is owned by :func:`own`;
    an object store's ``pyarrow.fs`` interface has no exclusive create, so there the lock is
    written where none is (or a stale one is), then read back :data:`STORED_SETTLE_S` later, and
    the writer whose record is not there any more gives way (:class:`Owned`). Two writers that
    both write within that pause of each other's check could both go on: a guard against the usual
    mistake (a study started twice, or resumed while it runs), not a consensus protocol."""
    if store.local is not None:
        with own(store.local, command, log) as me:
            yield me
        return
    lock = join(store.location, LOCK_NAME)
    with _exit_on_termination():
        stale = _read_stored(store)
        if stale is not None:
            _refuse_unless_stale(store.location, stale, lock)
        me = Owner.this_process(command)
        store.write_bytes(LOCK_NAME, me.to_json())
        time.sleep(STORED_SETTLE_S)
        now = _read_stored(store)
        if now is None or now.token != me.token:
            who = "another process" if now is None else now.describe()
            raise Owned(f"{store.location!r} was taken by {who} as this one started; wait for it to end")
        if stale is not None:
            gone = f"its owner, {stale.describe()}, is gone"
            (log or _stderr)(f"conseq: taking over {store.location!r}: {gone}")
        try:
            yield me
        finally:
            if os.getpid() == me.pid:
                try:
                    record = _read_stored(store)
                except Owned:
                    record = None
                if record is not None and record.token == me.token:
                    store.delete(LOCK_NAME)


def _read_stored(store: Storage) -> Owner | None:
    if not store.is_file(LOCK_NAME):
        return None
    try:
        raw = store.read_bytes(LOCK_NAME)
    except FileNotFoundError:  # released meanwhile
        return None
    return _parse(raw, join(store.location, LOCK_NAME), store.location)


# ----- the record ---------------------------------------------------------------------------
def _read(path: Path) -> tuple[Owner | None, bytes | None]:
    """The record in ``path`` and its bytes; (None, None) where there is none."""
    try:
        raw = path.read_bytes()
    except (FileNotFoundError, NotADirectoryError):
        return None, None
    return _parse(raw, str(path), str(path.parent)), raw


def _parse(raw: bytes, lock: str, directory: str) -> Owner:
    """The record in the bytes of the lock file ``lock`` (Owned, naming it, if unreadable)."""
    try:
        data = json.loads(raw)
        record = Owner(
            host=str(data["host"]),
            pid=int(data["pid"]),
            since=str(data.get("since", "?")),
            command=str(data.get("command", "?")),
            process_start=None if data.get("process_start") is None else int(data["process_start"]),
            boot_id=None if data.get("boot_id") is None else str(data["boot_id"]),
            pid_namespace=None if data.get("pid_namespace") is None else str(data["pid_namespace"]),
            token=str(data.get("token", "")),
        )
        if record.pid <= 0:
            raise ValueError(f"pid {record.pid}")
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise Owned(
            f"{lock!r} is not a readable lock ({type(exc).__name__}: {str(exc)[:100]}); "
            f"if no process writes {directory!r} any more, remove it"
        ) from None
    return record


# ----- is it alive? ---------------------------------------------------------------------------
def _process_start(pid: int) -> int | None:
    """The start time of process ``pid`` [clock ticks since boot] (Linux), None if unknown."""
    stat = _proc_stat(pid)
    return None if stat is None else int(stat[19])


def _proc_stat(pid: int) -> list[str] | None:
    """The fields of ``/proc/<pid>/stat`` after the command name (state first), None if unknown."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (OSError, ValueError):
        return None
    fields = text[text.rfind(")") + 2 :].split()
    return fields if len(fields) > 19 else None


def _boot_id() -> str | None:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip() or None
    except OSError:
        return None


def _pid_namespace() -> str | None:
    try:
        return os.readlink("/proc/self/ns/pid")
    except (OSError, AttributeError):
        return None


def _alive(record: Owner) -> bool:
    """Whether the process ``record`` names (on this host) still runs."""
    if os.name == "nt":  # os.kill(pid, 0) would end the process there: cannot tell, so alive
        return True
    boot = _boot_id()
    if record.boot_id and boot and record.boot_id != boot:
        return False  # the host was rebooted since
    try:
        os.kill(record.pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process: alive
    stat = _proc_stat(record.pid)
    if stat is not None:
        if stat[0] in ("Z", "X"):  # a zombie: it ended, its parent has not reaped it yet
            return False
        if record.process_start is not None and int(stat[19]) != record.process_start:
            return False  # the pid was reused by another process
    return True


def _refuse_unless_stale(directory: Path | str, record: Owner, lock: str | None = None) -> None:
    """Owned unless ``record`` (of the lock file ``lock``, default ``<directory>/owner.json``) names
    a process on this host that is gone."""
    lock = lock or str(lock_path(Path(directory)))
    namespace = _pid_namespace()
    elsewhere = record.host != socket.gethostname()
    if elsewhere or (record.pid_namespace and namespace and record.pid_namespace != namespace):
        where = "this host" if elsewhere else "this process (another pid namespace: a container?)"
        raise Owned(
            f"{str(directory)!r} is being written by {record.describe()}, which {where} cannot "
            f"check; if no process there writes it any more, remove {lock!r}"
        )
    if _alive(record):
        raise Owned(
            f"{str(directory)!r} is being written by {record.describe()}; wait for it to end, or stop it"
        )


# ----- taking and giving back ---------------------------------------------------------------
def _acquire(directory: Path, command: str, log: Callable[[str], None]) -> Owner:
    path = lock_path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    me = Owner.this_process(command)
    data = me.to_json()
    deadline = time.monotonic() + 5.0
    while True:
        if _create_exclusive(path, data, me.token):
            return me
        record, raw = _read(path)
        if record is None and time.monotonic() < deadline:  # released meanwhile: try again
            continue
        if record is None:
            raise Owned(f"{str(path)!r} keeps appearing and vanishing; another process is starting there")
        _refuse_unless_stale(directory, record)
        with _takeover_guard(path, deadline):
            if _read(path)[1] == raw:  # still the stale lock (no one took it over meanwhile)
                _replace(path, data, me.token)
                log(f"conseq: taking over {str(directory)!r}: its owner, {record.describe()}, is gone")
                return me


def _create_exclusive(path: Path, data: bytes, token: str) -> bool:
    """Create ``path`` holding ``data`` unless it exists (False then); never half-written."""
    tmp = path.with_name(f".{path.name}.{token}.tmp")
    tmp.write_bytes(data)
    try:
        os.link(tmp, path)
        return True
    except FileExistsError:
        return False
    except OSError:  # a file system without hard links
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        return True
    finally:
        tmp.unlink(missing_ok=True)


def _replace(path: Path, data: bytes, token: str) -> None:
    tmp = path.with_name(f".{path.name}.{token}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


@contextlib.contextmanager
def _takeover_guard(path: Path, deadline: float) -> Iterator[None]:
    guard = path.with_name(f".{path.name}.takeover")
    while True:
        try:
            os.close(os.open(guard, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
            break
        except FileExistsError:
            try:
                if time.time() - guard.stat().st_mtime > _TAKEOVER_STALE_S:
                    guard.unlink(missing_ok=True)
                    continue
            except FileNotFoundError:
                continue
            if time.monotonic() > deadline:
                raise Owned(
                    f"another process is taking over {str(path.parent)!r}; try again "
                    f"(or remove {str(guard)!r} if it stays)"
                ) from None
            time.sleep(0.02)
    try:
        yield
    finally:
        guard.unlink(missing_ok=True)


def _release(path: Path, me: Owner) -> None:
    """Remove ``path`` if it is still ``me``'s lock (and this is ``me``'s process, not a fork)."""
    if os.getpid() != me.pid:
        return
    try:
        record, _ = _read(path)
    except Owned:
        return
    if record is not None and record.token == me.token:
        path.unlink(missing_ok=True)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _raise_exit(signum, _frame) -> None:
    raise SystemExit(128 + signum)


@contextlib.contextmanager
def _exit_on_termination() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise SystemExit (so that the lock's ``finally``
    runs) where they would kill the process outright; their handlers are restored after it."""
    restore = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
            if sig is not None and signal.getsignal(sig) == signal.SIG_DFL:
                restore[sig] = signal.signal(sig, _raise_exit)
    try:
        yield
    finally:
        for sig, handler in restore.items():
            signal.signal(sig, handler)
