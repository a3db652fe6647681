"""Checks the commands share: a finished run to read, backend options from ``key=value``, a JSON path.

Each raises :class:`~conseq.errors.ConfigError` with one line naming the bad value, which the CLI
prints before exiting with status 2.
"""

from __future__ import annotations

from pathlib import Path

from conseq.errors import ConfigError
from conseq.run.rundir import nearest_existing


def backend_options(backend: str, assignments: list[str], base: dict | None = None) -> dict:
    """``base`` options of ``backend`` with ``key=value`` strings over them (values as for
    ``--set``), checked by :func:`conseq.run.config.check_backend_options`. MuJoCo's options always
    name the mode and the servo model (their defaults where not given), so every physics result
    names them."""
    from conseq.env.sim import BACKENDS
    from conseq.run.config import check_backend_options, coerce_value

    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    options = dict(base or {})
    for item in assignments:
        key, eq, raw = item.partition("=")
        if not eq or not key.strip():
            raise ConfigError(f"--backend-option {item!r} must look like key=value (for example mode=settle)")
        options[key.strip()] = coerce_value(raw.strip())
    check_backend_options(backend, options)
    if backend == "mujoco":
        options = {"mode": "dynamic", "servo": "ur5e", **options}
    return options


def check_run(run: Path, seed: int | None, command: str = "evaluate") -> dict:
    """The config of the finished run in ``run`` with a readable policy.pt (that holds ``seed``
    where it is given), with ``policy_seeds`` and ``has_critics`` added; ConfigError / RunDirError
    otherwise, naming ``command``."""
    from conseq.deploy.policy import read_policy_file
    from conseq.env.tasks import TASKS
    from conseq.run.rundir import RunDir

    if not run.is_dir():
        raise ConfigError(f"{str(run)!r} is not a directory ({command} takes a finished run directory)")
    rundir = RunDir(run)
    config = rundir.read_config()
    if config.get("task") not in TASKS or not isinstance(config.get("seeds"), list):
        raise ConfigError(f"{str(rundir.config)!r} is not a training run's config (no task and seeds)")
    state = rundir.status()
    if state != "finished":
        raise ConfigError(
            f"the run in {str(run)!r} is not finished (status: {state or 'none'}); {command} takes a "
            f"finished run (continue this one with conseq train --resume {run})"
        )
    if not rundir.policy.exists():
        raise ConfigError(f"no policy.pt in {str(run)!r}: its run finished without saving its policies")
    try:
        blob = read_policy_file(rundir.policy)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    seeds = blob["seeds"]
    if seed is not None and seed not in seeds:
        raise ConfigError(f"seed {seed} is not in {str(run)!r}; its seeds: {', '.join(map(str, seeds))}")
    return {**config, "policy_seeds": seeds, "has_critics": "critic" in blob}


def check_json_path(path: Path, flag: str = "--json") -> None:
    """A file ``flag`` may write: not a folder, under a folder (made later where missing)."""
    if path.is_dir():
        raise ConfigError(f"{flag} {str(path)!r} is a folder; give a file name")
    parent = nearest_existing(path)
    if not parent.is_dir():
        raise ConfigError(f"{flag} {str(path)!r}: {str(parent)!r} is a file, not a folder")
