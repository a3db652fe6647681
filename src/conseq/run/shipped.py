"""The TOML files that ship inside the package: training configs and study presets, found by name."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from conseq.errors import ConfigError

#: Kind of shipped file -> its folder in the package (``conseq train --config NAME``,
#: ``conseq study --preset NAME``).
FOLDERS = {"config": "configs", "preset": "presets"}


def shipped_names(kind: str) -> list[str]:
    """The names of the shipped files of ``kind`` ("config" or "preset"), sorted."""
    folder = resources.files("conseq") / FOLDERS[kind]
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def find_shipped(name_or_path: str | Path, kind: str) -> Path:
    """A file's path: the path itself where it exists, else the shipped file of ``kind`` so named;
    ConfigError listing the shipped names otherwise."""
    path = Path(name_or_path)
    if path.exists():
        return path
    shipped = resources.files("conseq") / FOLDERS[kind] / f"{name_or_path}.toml"
    if path.suffix == "" and len(path.parts) == 1 and shipped.is_file():
        return Path(str(shipped))
    names = ", ".join(shipped_names(kind))
    if path.suffix or len(path.parts) > 1:
        raise ConfigError(f"{kind} file {str(path)!r} does not exist (shipped {kind}s: {names})")
    raise ConfigError(
        f"{kind} {str(name_or_path)!r} is neither a file nor a shipped {kind}; shipped {kind}s: {names}"
    )
