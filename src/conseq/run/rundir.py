"""The run directory: what a training run writes, and how (atomically).

``config.json`` (written first), ``status.json`` ('running' or 'finished'), ``episodes.parquet``,
``steps.parquet``, ``evals.parquet``, ``checkpoint.pt`` (everything needed to resume) and
``policy.pt`` (each agent's actor when it finished its episodes) and, unless switched off,
``tb/seed_<seed>/`` (TensorBoard event files, see :mod:`conseq.run.tensorboard`); ``owner.json``
while a process writes it (see :mod:`conseq.run.ownership`).

A run directory is input too (``--resume``, ``render --policy``): reading one that is damaged or
foreign raises :class:`RunDirError` naming the file and what is wrong with it.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import pandas as pd

#: The states ``status.json`` may hold.
STATES = ("running", "finished")


class RunDirError(ValueError):
    """A run directory (or one of its files) is missing, damaged or not a conseq run's."""


class RunFinished(Exception):
    """The run asked to be continued has finished already."""


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}".rstrip(": ")


_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it over ``path``.

    A reader (or a run killed midway) sees the old file or the new one, never half of one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def nearest_existing(path: Path) -> Path:
    """The closest of ``path``'s folders that exists: where a file at ``path`` would be written
    once its missing folders are made (the caller checks that it is a writable folder)."""
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    return parent


def json_bytes(data: dict) -> bytes:
    """How conseq writes a JSON file: indented, keys sorted, one newline at the end."""
    return (json.dumps(data, indent=2, sort_keys=True) + "\n").encode()


def write_json(path: Path, data: dict) -> None:
    atomic_write(path, lambda tmp: tmp.write_bytes(json_bytes(data)))


def write_parquet(path: Path, frame: pd.DataFrame) -> None:
    atomic_write(path, lambda tmp: frame.to_parquet(tmp, index=False))


def git_commit() -> str | None:
    """The commit of the source tree this package runs from, if it is a git checkout."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


#: CPU flags of /proc/cpuinfo and the instructions they name, widest first (:func:`machine`).
VECTOR_ISAS = (("avx512_bf16", "AVX-512 BF16"), ("avx512f", "AVX-512"), ("avx2", "AVX2"))
#: Each of them ranked (AVX2 0, AVX-512 1, AVX-512 BF16 2), and the rank of the widest that each
#: ``ATEN_CPU_CAPABILITY`` value lets torch use (``default``: none of them; ``avx512`` is torch's
#: widest, bfloat16 included, so it limits nothing).
VECTOR_ISA_RANK = {name: len(VECTOR_ISAS) - 1 - i for i, (_, name) in enumerate(VECTOR_ISAS)}
ATEN_LIMITS = {"default": -1, "avx2": 0, "avx512": 2}


def machine() -> str:
    """The machine a result was measured on, as a speed figure needs it: architecture, cores, the
    CPU's model and its widest vector instructions (``AVX-512 BF16``, ``AVX-512``, ``AVX2``: what
    float32 and bfloat16 products run at), e.g. ``x86_64, 2 cores, AMD EPYC, AVX2``. The model and
    instructions come from /proc/cpuinfo, and are left out where it is missing (not Linux). Where
    ``ATEN_CPU_CAPABILITY`` limits torch's kernels below the CPU's widest (``benchmarks/as_avx2.sh``),
    the limit follows: ``AMD EPYC, AVX-512 BF16 limited to AVX2``."""
    model, flags = "", set()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and not model:
                model = value.strip()
            elif key.strip() == "flags" and not flags:
                flags = set(value.split())
    isa = next((name for flag, name in VECTOR_ISAS if flag in flags), "")
    limit = os.environ.get("ATEN_CPU_CAPABILITY", "").strip().lower()
    if isa and ATEN_LIMITS.get(limit, len(VECTOR_ISAS)) < VECTOR_ISA_RANK[isa]:
        isa = f"{isa} limited to {limit.upper()}"
    return ", ".join(p for p in (platform.machine(), f"{os.cpu_count()} cores", model, isa) if p)


def provenance() -> dict[str, str | None]:
    """Where a result comes from: the source commit, the command line and the machine
    (:func:`machine`)."""
    return {
        "commit": git_commit(),
        "command": shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "machine": machine(),
    }


class RunDir:
    """Paths and status of one run directory."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    config = property(lambda self: self.root / "config.json")
    status_file = property(lambda self: self.root / "status.json")
    episodes = property(lambda self: self.root / "episodes.parquet")
    steps = property(lambda self: self.root / "steps.parquet")
    evals = property(lambda self: self.root / "evals.parquet")
    checkpoint = property(lambda self: self.root / "checkpoint.pt")
    policy = property(lambda self: self.root / "policy.pt")
    tensorboard = property(lambda self: self.root / "tb")

    def status(self) -> str | None:
        """'running', 'finished', or None where no run has started here."""
        if not self.status_file.exists():
            return None
        return parse_status(self.status_file.read_bytes(), str(self.status_file))

    def set_status(self, state: str, **extra) -> None:
        write_json(self.status_file, {"state": state, **extra})

    def read_config(self) -> dict:
        """The contents of ``config.json`` (a dict; RunDirError if missing or not JSON)."""
        if not self.config.is_file():
            raise RunDirError(f"{str(self.root)!r} holds no run (no config.json)")
        data = self._read_json(self.config)
        if not isinstance(data, dict):
            raise RunDirError(
                f"{str(self.config)!r} is not a run's config (expected a JSON table, got "
                f"{type(data).__name__})"
            )
        return data

    def load_checkpoint(self) -> dict:
        """The contents of ``checkpoint.pt`` (RunDirError if it is truncated or not a checkpoint)."""
        import torch

        try:
            state = torch.load(self.checkpoint, weights_only=True, map_location="cpu")
        except Exception as exc:  # a damaged zip, an unpickling error, a foreign file: several types
            raise RunDirError(
                f"{str(self.checkpoint)!r} cannot be read: truncated, or not a torch file ("
                f"{_first_line(exc)})"
            ) from None
        if not isinstance(state, dict) or "step_count" not in state:
            raise RunDirError(f"{str(self.checkpoint)!r} is not a conseq training checkpoint")
        return state

    @staticmethod
    def _read_json(path: Path):
        return _parse_json(path.read_bytes(), str(path))


def _parse_json(raw: bytes, where: str):
    try:
        return json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunDirError(f"{where!r} is not valid JSON ({_first_line(exc)})") from None


def parse_status(raw: bytes, where: str) -> str:
    """The state a ``status.json``'s bytes hold (RunDirError naming ``where`` if it holds none)."""
    data = _parse_json(raw, where)
    state = data.get("state") if isinstance(data, dict) else None
    if state not in STATES:
        raise RunDirError(
            f"{where!r} is not a run status (expected a state of {' or '.join(STATES)}, got {str(data)[:60]})"
        )
    return state
