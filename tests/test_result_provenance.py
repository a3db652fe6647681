"""Every committed result file names the commit of the code that wrote it, the command that did and
the machine it ran on.

The rule (docs/design.md, "Result provenance"), for each file that git tracks under docs/results/
(``git ls-files``, so untracked files do not count; without git, every file there):

* it carries its provenance itself: a JSON object with a top-level ``"provenance": {"commit",
  "command", "machine"}`` block or top-level ``"commit"``, ``"command"`` and ``"machine"`` keys
  (what ``conseq evaluate``, ``conseq oracle`` and ``benchmarks/robustness.py`` write,
  ``rundir.provenance``); or
* an entry of the sidecar ``PROVENANCE.toml`` nearest above it (its own folder, else the closest
  parent folder under docs/results/ that has one) names it, by path relative to the sidecar's
  folder or by an ``fnmatch`` glob (``*`` also matches ``/``), with a ``commit`` (one, or a list
  where the docs name several), a ``command`` and a ``machine``, and optionally a ``note``.
  A file that records part of it (the peers' result.json: a commit and a machine, no command)
  takes the rest from its sidecar, and where both name a commit they agree.

Exempt are the files people write, not commands: ``README.md`` pages, docs/results/research.md, a
study's input ``preset.toml`` and ``config.toml`` (the commands in the sidecar name them) and the
sidecars themselves.
Reports that a command writes (a study's ``report.md``, ``index.html``, ``summary.csv``, figures)
are not exempt. Every commit named is 7-40 hex digits (and, in a full clone, a commit of the
repository); every sidecar pattern names a committed file, and no file matches two entries.
"""

from __future__ import annotations

import fnmatch
import functools
import json
import re
import subprocess
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
SIDECAR = "PROVENANCE.toml"
EXEMPT_NAMES = {"README.md", "preset.toml", "config.toml", SIDECAR}
EXEMPT_PATHS = {"research.md"}
HEX = re.compile(r"[0-9a-f]{7,40}")
ENTRY_KEYS = {"files", "commit", "command", "machine", "note"}


def committed_files(results: Path) -> list[str]:
    """The files under ``results`` that git tracks (paths relative to it); every file there without git."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z", "--", "."], cwd=results, capture_output=True, text=True, timeout=30
        )
        listed = [name for name in out.stdout.split("\0") if name] if out.returncode == 0 else []
    except (OSError, subprocess.SubprocessError):
        listed = []
    if listed:
        return sorted(name for name in listed if (results / name).is_file())
    return sorted(p.relative_to(results).as_posix() for p in results.rglob("*") if p.is_file())


def exempt(rel: str) -> bool:
    return rel.rsplit("/", 1)[-1] in EXEMPT_NAMES or rel in EXEMPT_PATHS


def sidecar_folder(rel: str, sidecars: set[str]) -> str | None:
    """The folder (relative to docs/results, '' for itself) of the sidecar nearest above ``rel``."""
    parts = rel.split("/")[:-1]
    for i in range(len(parts), -1, -1):
        folder = "/".join(parts[:i])
        if f"{folder}/{SIDECAR}".lstrip("/") in sidecars:
            return folder
    return None


def commits_of(value) -> list:
    return value if isinstance(value, list) else [value]


def in_file(path: Path) -> dict[str, object]:
    """The commit, command and machine a JSON result records itself ({} for other files and for none)."""
    if path.suffix != ".json":
        return {}
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError):
        return {}
    if not isinstance(data, dict):
        return {}
    block = data.get("provenance") if isinstance(data.get("provenance"), dict) else {}
    found = {}
    for key in ("commit", "command", "machine"):
        value = block.get(key) or data.get(key)
        if value:
            found[key] = value
    return found


def entry_problems(where: str, entry) -> list[str]:
    if not isinstance(entry, dict):
        return [f"{where}: an entry is not a table"]
    problems = [f"{where}: unknown key {key!r}" for key in sorted(set(entry) - ENTRY_KEYS)]
    files = entry.get("files")
    if not (isinstance(files, list) and files and all(isinstance(f, str) and f for f in files)):
        problems.append(f"{where}: 'files' must be a non-empty list of names or globs")
    commits = commits_of(entry.get("commit"))
    if not commits or not all(isinstance(c, str) and HEX.fullmatch(c) for c in commits):
        got = entry.get("commit")
        problems.append(f"{where}: 'commit' must be 7-40 hex digits (or a list of them), got {got!r}")
    if not (isinstance(entry.get("command"), str) and entry["command"].strip()):
        problems.append(f"{where}: 'command' must be a non-empty string")
    for key in ("machine", "note"):
        if key in entry and not isinstance(entry[key], str):
            problems.append(f"{where}: {key!r} must be a string")
    return problems


def check(results: Path, files: list[str]) -> tuple[list[str], set[str]]:
    """Every problem with the provenance of ``files`` (relative to ``results``), and the commits named."""
    problems: list[str] = []
    named: set[str] = set()
    sidecars = {rel for rel in files if rel.rsplit("/", 1)[-1] == SIDECAR}
    entries: dict[str, list[dict]] = {}
    for rel in sorted(sidecars):
        folder = rel.rpartition("/")[0]
        try:
            data = tomllib.loads((results / rel).read_text())
        except tomllib.TOMLDecodeError as exc:
            problems.append(f"{rel}: not TOML ({exc})")
            continue
        if other := sorted(set(data) - {"entry"}):
            problems.append(f"{rel}: only [[entry]] tables belong here, found {other}")
        good = []
        for i, entry in enumerate(data.get("entry", [])):
            found = entry_problems(f"{rel} entry {i + 1}", entry)
            problems += found
            if not found:
                good.append(entry)
                named.update(commits_of(entry["commit"]))
        entries[folder] = good

    matched: dict[tuple[str, int, str], int] = {}
    for folder, folder_entries in entries.items():
        for i, entry in enumerate(folder_entries):
            for pattern in entry["files"]:
                matched[folder, i, pattern] = 0
    for rel in files:
        if exempt(rel):
            continue
        own = in_file(results / rel)
        if own.get("commit"):
            if not (isinstance(own["commit"], str) and HEX.fullmatch(own["commit"])):
                problems.append(f"{rel}: its commit {own['commit']!r} is not 7-40 hex digits")
            else:
                named.add(own["commit"])
        folder = sidecar_folder(rel, sidecars)
        hits = []
        if folder is not None:
            name = rel[len(folder) + 1 :] if folder else rel
            for i, entry in enumerate(entries.get(folder, [])):
                patterns = [p for p in entry["files"] if fnmatch.fnmatchcase(name, p)]
                for pattern in patterns:
                    matched[folder, i, pattern] += 1
                if patterns:
                    hits.append(entry)
        if len(hits) > 1:
            problems.append(f"{rel}: {len(hits)} entries of {folder}/{SIDECAR} name it (one may)")
        entry = hits[0] if len(hits) == 1 else {}
        missing = [key for key in ("commit", "command", "machine") if not (own.get(key) or entry.get(key))]
        if missing:
            where = f"{folder}/{SIDECAR}".lstrip("/") if folder is not None else f"a {SIDECAR} in its folder"
            hint = ""
            if folder is None and any((results / p / SIDECAR).is_file() for p in Path(rel).parents):
                hint = f" (a {SIDECAR} above it is not committed: git add it)"
            problems.append(f"{rel}: no {' and no '.join(missing)}, neither in the file nor in {where}{hint}")
        if own.get("commit") and entry.get("commit"):
            theirs = commits_of(entry["commit"])
            if not any(own["commit"].startswith(c) or c.startswith(own["commit"]) for c in theirs):
                problems.append(f"{rel}: records commit {own['commit']} but its sidecar entry says {theirs}")
    for (folder, i, pattern), count in matched.items():
        if not count:
            where = f"{folder}/{SIDECAR}".lstrip("/")
            problems.append(f"{where} entry {i + 1}: {pattern!r} names no committed result file (stale)")
    return problems, named


@functools.cache
def repository_check() -> tuple[tuple[str, ...], frozenset[str]]:
    problems, named = check(RESULTS, committed_files(RESULTS))
    return tuple(problems), frozenset(named)


def test_every_result_file_has_a_commit_a_command_and_a_machine():
    problems, named = repository_check()
    assert not problems, "\n".join(problems)
    assert named


def test_every_named_commit_is_in_the_repository():
    """In a full clone: a typo in a commit is a commit that does not exist."""
    _, named = repository_check()
    try:
        shallow = subprocess.run(
            ["git", "rev-parse", "--is-shallow-repository"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError):
        pytest.skip("no git")
    if shallow.returncode != 0 or shallow.stdout.strip() != "false":
        pytest.skip("not a full git clone")
    commits = sorted(named)
    out = subprocess.run(
        ["git", "cat-file", "--batch-check"],
        cwd=ROOT,
        input="".join(f"{c}^{{commit}}\n" for c in commits),
        capture_output=True,
        text=True,
        timeout=30,
    )
    answers = out.stdout.splitlines()
    bad = [c for c, answer in zip(commits, answers) if answer.split()[1:2] != ["commit"]]
    assert len(answers) == len(commits) and not bad, f"not commits of this repository: {bad}"


def _tree(tmp_path: Path, files: dict[str, str]) -> list[str]:
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    return sorted(files)


SIDE = (
    '[[entry]]\nfiles = ["a.csv", "figs/*.png"]\ncommit = "abc1234"\ncommand = "conseq report r --out x"\n'
    'machine = "2-core x86-64"\n'
)


def test_the_check_accepts_in_file_and_sidecar_provenance(tmp_path):
    files = _tree(
        tmp_path,
        {
            "s/README.md": "# human\n",
            "s/PROVENANCE.toml": SIDE,
            "s/a.csv": "x\n",
            "s/figs/f.png": "",
            "s/new.json": json.dumps(
                {"commit": "0123456789abcdef", "command": "conseq evaluate r", "machine": "m", "x": 1}
            ),
            "s/block.json": json.dumps(
                {"provenance": {"commit": "fedcba9", "command": "conseq oracle", "machine": "m"}}
            ),
        },
    )
    assert check(tmp_path, files) == ([], {"abc1234", "0123456789abcdef", "fedcba9"})


@pytest.mark.parametrize(
    ("files", "expected"),
    [
        ({"s/b.parquet": ""}, "s/b.parquet: no commit and no command"),
        ({"s/PROVENANCE.toml": SIDE, "s/a.csv": "", "s/figs/f.png": "", "s/c.png": ""}, "s/c.png: no commit"),
        ({"s/PROVENANCE.toml": SIDE, "s/a.csv": ""}, "'figs/*.png' names no committed result file"),
        ({"s/PROVENANCE.toml": SIDE.replace("abc1234", "HEAD~1"), "s/a.csv": "", "s/figs/f.png": ""}, "hex"),
        ({"s/PROVENANCE.toml": SIDE + SIDE, "s/a.csv": "", "s/figs/f.png": ""}, "2 entries"),
        ({"s/old.json": json.dumps({"commit": "abc1234"})}, "s/old.json: no command"),
        ({"s/m.json": json.dumps({"commit": "abc1234", "command": "c"})}, "s/m.json: no machine"),
        (
            {
                "s/PROVENANCE.toml": SIDE.replace("a.csv", "r.json"),
                "s/r.json": '{"commit": "9999999"}',
                "s/figs/f.png": "",
            },
            "records commit 9999999",
        ),
        ({"s/report.md": "# Study report\n"}, "s/report.md: no commit"),
    ],
    ids=["nothing", "unnamed", "stale", "not-hex", "ambiguous", "half-in-file", "no-machine", "disagree"]
    + ["report.md"],
)
def test_the_check_finds_what_is_missing(tmp_path, files, expected):
    problems, _ = check(tmp_path, _tree(tmp_path, files))
    assert any(expected in p for p in problems), problems


def test_without_git_every_file_counts(tmp_path):
    files = _tree(tmp_path, {"s/a.csv": "", "s/figs/f.png": "", "README.md": ""})
    assert committed_files(tmp_path) == files


def test_the_machine_names_its_cpu_and_vector_instructions(tmp_path, monkeypatch):
    from conseq.run import rundir

    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nmodel name\t: AMD EPYC 7B13\nflags\t\t: fpu sse2 avx avx2 fma\n" * 2)
    real_path = rundir.Path
    monkeypatch.setattr(rundir, "Path", lambda p: cpuinfo if p == "/proc/cpuinfo" else real_path(p))
    monkeypatch.setattr(rundir.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(rundir.platform, "machine", lambda: "x86_64")
    monkeypatch.delenv("ATEN_CPU_CAPABILITY", raising=False)
    assert rundir.machine() == "x86_64, 2 cores, AMD EPYC 7B13, AVX2"
    cpuinfo.write_text("model name\t: Xeon\nflags\t\t: avx2 avx512f avx512_bf16\n")
    assert rundir.machine().endswith("Xeon, AVX-512 BF16")
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "avx2")  # benchmarks/as_avx2.sh
    assert rundir.machine().endswith("Xeon, AVX-512 BF16 limited to AVX2")
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "avx512")  # torch's widest: no limit
    assert rundir.machine().endswith("Xeon, AVX-512 BF16")
    cpuinfo.write_text("model name\t: AMD EPYC 7B13\nflags\t\t: avx2\n")
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "avx2")  # as_avx2.sh on an AVX2 machine limits nothing
    assert rundir.machine().endswith("AMD EPYC 7B13, AVX2")
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "default")
    assert rundir.machine().endswith("AMD EPYC 7B13, AVX2 limited to DEFAULT")
    monkeypatch.delenv("ATEN_CPU_CAPABILITY")
    cpuinfo.unlink()  # not Linux
    assert rundir.machine() == "x86_64, 2 cores"
    assert rundir.provenance()["machine"] == "x86_64, 2 cores"
