"""Storage locations: where a study (or a run) lives when the machines that train it share no disk.

A location is a local path (``out/study``, a mounted NFS path) or a URI of a file system that
``pyarrow.fs`` reaches (``file:///abs/path``, ``s3://bucket/prefix``, ``gs://bucket/prefix``,
``hdfs://host:port/path``): the file system layer Ray itself uses for its storage. :func:`open_storage`
resolves one; :meth:`Storage.probe` writes, reads back and removes a small file, so that storage that
is unreachable or read-only is refused before anything is trained.

Files are written atomically: a reader (a progress line, the report, a job resuming elsewhere) sees
the old file or the new one, never part of one. On a file system with an atomic rename (local,
NFS, HDFS) a file is written under a hidden temporary name beside its final one (``.<name>.<hex>.tmp``,
which every listing here skips) and then renamed over it; on an object store (S3, GCS), whose
"rename" is a copy, the final object is written in one upload, which the store makes visible only
when it completes (a single PUT, or a multipart upload's completion).
"""

from __future__ import annotations

import re
import shutil
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import pyarrow.fs as pafs

from conseq.errors import ConfigError

#: Schemes a location may name (``pyarrow.fs.FileSystem.from_uri``'s).
SCHEMES = ("file", "s3", "gs", "gcs", "hdfs", "viewfs")
#: Object stores: no atomic rename, but an object appears whole when its upload completes.
_OBJECT_STORES = ("s3", "gcs")
#: How long [s] a GCS client retries a request (a URI's ``?retry_limit_seconds=`` overrides it):
#: pyarrow's default, 15 minutes, would keep an unreachable bucket's refusal waiting that long.
GCS_RETRY_LIMIT_S = 15
#: Bytes per read while a file is copied to or from storage (8 MiB).
_CHUNK_BYTES = 8 << 20
_URI = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]*)://")


class StorageError(ConfigError):
    """A storage location of an unknown scheme, unreachable, or not writable."""


def is_uri(location: str | Path) -> bool:
    return bool(_URI.match(str(location)))


def join(location: str | Path, *parts: str) -> str:
    """``location`` / ``parts``, as a location string (``s3://b/x`` stays a URI)."""
    text = str(location)
    if is_uri(text):
        base, mark, query = text.partition("?")  # options (``?region=``) stay at the end
        return "/".join([base.rstrip("/"), *parts]) + mark + query
    return str(Path(text, *parts))


#: The name of the lock file that guards a run or study directory (:mod:`conseq.run.ownership`).
LOCK_NAME = "owner.json"


def is_lock_file(name: str) -> bool:
    """Whether ``name`` (in a directory) is the lock or one of its transient files."""
    return name == LOCK_NAME or name.startswith(f".{LOCK_NAME}.")


def hidden(name: str) -> bool:
    """Whether a file name is a temporary or lock file that listings and copies skip."""
    return name.startswith(".") or is_lock_file(name)


@dataclass(frozen=True)
class Storage:
    """A directory on a file system: ``fs`` and ``root`` (the directory's path on it); ``location``
    is how it was named (a path or a URI)."""

    fs: pafs.FileSystem
    root: str
    location: str

    @property
    def local(self) -> Path | None:
        """The directory as a local path where the file system is this machine's, else None."""
        return Path(self.root) if isinstance(self.fs, pafs.LocalFileSystem) else None

    def child(self, *parts: str) -> Storage:
        return Storage(self.fs, "/".join([self.root.rstrip("/"), *parts]), join(self.location, *parts))

    def _path(self, rel: str) -> str:
        return f"{self.root.rstrip('/')}/{rel}" if rel else self.root

    # ----- reading ------------------------------------------------------------------------
    def exists(self, rel: str = "") -> bool:
        return self.fs.get_file_info(self._path(rel)).type != pafs.FileType.NotFound

    def is_file(self, rel: str) -> bool:
        return self.fs.get_file_info(self._path(rel)).type == pafs.FileType.File

    def read_bytes(self, rel: str) -> bytes:
        with self.fs.open_input_stream(self._path(rel)) as stream:
            return stream.read()

    def files(self, rel: str = "") -> list[str]:
        """The files under ``rel`` (paths relative to it, sorted), temporary and lock files left out."""
        base = self._path(rel)
        if self.fs.get_file_info(base).type != pafs.FileType.Directory:
            return []
        # allow_not_found: a directory removed since (the probe's own, say) lists as empty
        infos = self.fs.get_file_info(pafs.FileSelector(base, recursive=True, allow_not_found=True))
        out = []
        for info in infos:
            if info.type != pafs.FileType.File:
                continue
            relative = PurePosixPath(info.path).relative_to(PurePosixPath(base))
            if not any(hidden(part) for part in relative.parts):
                out.append(str(relative))
        return sorted(out)

    def entries(self) -> list[str]:
        """The names directly in the directory, lock files left out (none where it is missing)."""
        if self.fs.get_file_info(self.root).type != pafs.FileType.Directory:
            return []
        infos = self.fs.get_file_info(pafs.FileSelector(self.root, allow_not_found=True))
        return sorted(i.base_name for i in infos if not hidden(i.base_name))

    # ----- writing ------------------------------------------------------------------------
    def write_bytes(self, rel: str, data: bytes) -> None:
        """Write ``data`` to ``rel`` atomically (see the module's docstring)."""
        self._write(rel, lambda stream: stream.write(data))

    def upload(self, source: Path, rel: str) -> None:
        """Copy the local file ``source`` to ``rel`` atomically, streamed in chunks (a checkpoint
        is not read into memory whole)."""
        with open(source, "rb") as f:
            self._write(rel, lambda stream: shutil.copyfileobj(f, stream, _CHUNK_BYTES))

    def download(self, rel: str, target: Path, skip: Iterable[str] = ()) -> list[str]:
        """Copy the files under ``rel`` into the local directory ``target`` (except the names in
        ``skip``), streamed in chunks; returns the files copied."""
        skip = set(skip)
        copied = []
        for name in self.files(rel):
            if PurePosixPath(name).name in skip:
                continue
            out = Path(target) / name
            out.parent.mkdir(parents=True, exist_ok=True)
            with self.fs.open_input_stream(self._path(f"{rel}/{name}" if rel else name)) as stream:
                with open(out, "wb") as f:
                    shutil.copyfileobj(stream, f, _CHUNK_BYTES)
            copied.append(name)
        return copied

    def _write(self, rel: str, fill: Callable[[Any], object]) -> None:
        """Create ``rel`` atomically with what ``fill`` writes into an output stream."""
        path = self._path(rel)
        parent = path.rsplit("/", 1)[0]
        self.fs.create_dir(parent, recursive=True)
        if self.fs.type_name in _OBJECT_STORES:
            with self.fs.open_output_stream(path) as stream:
                fill(stream)
            return
        name = path.rsplit("/", 1)[1]
        tmp = f"{parent}/.{name}.{uuid.uuid4().hex}.tmp"
        try:
            with self.fs.open_output_stream(tmp) as stream:
                fill(stream)
            self.fs.move(tmp, path)
        except BaseException:
            if self.fs.get_file_info(tmp).type != pafs.FileType.NotFound:
                self.fs.delete_file(tmp)
            raise

    def delete(self, rel: str) -> None:
        path = self._path(rel)
        if self.fs.get_file_info(path).type == pafs.FileType.Directory:
            self.fs.delete_dir(path)
        elif self.fs.get_file_info(path).type == pafs.FileType.File:
            self.fs.delete_file(path)

    def check_reachable(self) -> None:
        """:class:`StorageError` (one line) where the storage does not answer a look-up of its
        directory; reads only."""
        try:
            self.fs.get_file_info(self.root)
        except OSError as exc:
            raise StorageError(f"cannot reach storage {self.location!r}: {_first_line(exc)}") from None

    def probe(self) -> None:
        """Create the directory, write a small file in it, read it back and remove it (and the
        directories it created): :class:`StorageError` (one line) where the storage cannot be
        reached or written. Changes nothing."""
        name = f".conseq-probe-{uuid.uuid4().hex}"
        token = uuid.uuid4().bytes
        try:
            missing = None  # the outermost directory that does not exist yet
            path = PurePosixPath(self.root)
            while self.fs.get_file_info(str(path)).type == pafs.FileType.NotFound and path != path.parent:
                missing, path = str(path), path.parent
            self.fs.create_dir(self.root, recursive=True)
            with self.fs.open_output_stream(self._path(name)) as stream:
                stream.write(token)
            back = self.read_bytes(name)
            self.fs.delete_file(self._path(name))
            if missing is not None:
                self.fs.delete_dir(missing)
        except OSError as exc:
            raise StorageError(f"cannot write to storage {self.location!r}: {_first_line(exc)}") from None
        if back != token:
            raise StorageError(f"storage {self.location!r} does not read back what was written to it")


def open_storage(location: str | Path) -> Storage:
    """The storage at ``location`` (a local path or a URI); :class:`StorageError` (one line) for
    an unknown scheme or a file system that cannot be reached (its client fails to start)."""
    text = str(location)
    match = _URI.match(text)
    if not match:
        return Storage(pafs.LocalFileSystem(), str(Path(text).absolute()), text)
    scheme = match.group(1).lower()
    if scheme not in SCHEMES:
        raise StorageError(
            f"unknown storage scheme {scheme + '://'!r} in {text!r}; give a local path or a URI "
            f"of {', '.join(s + '://' for s in SCHEMES)}"
        )
    uri = text
    if scheme in ("gs", "gcs") and "retry_limit_seconds=" not in text:  # its client retries for minutes
        uri += f"{'&' if '?' in text else '?'}retry_limit_seconds={GCS_RETRY_LIMIT_S}"
    try:
        fs, path = pafs.FileSystem.from_uri(uri)
    except (OSError, ValueError) as exc:
        raise StorageError(f"cannot reach storage {text!r}: {_first_line(exc)}") from None
    return Storage(fs, path.rstrip("/") or "/", text)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0][:200] if text else type(exc).__name__
