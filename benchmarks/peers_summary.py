"""The head-to-head's page: the peers' ``result.json`` files (benchmarks/peers.py) beside the strong
study's runs, one table per task, mean over seeds with a 95% bootstrap interval; the screen's table
(every configuration, seed by seed); and the learning curves of chosen configurations beside the
strong recipe's, one figure per task."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from conseq.analysis import stats as S
from conseq.analysis.peers import OBS_LABELS, PEER_LABELS, peer_results, sac_measures
from conseq.analysis.peers import converged_before_the_end as _converged
from conseq.analysis.reportparts import data_rng
from conseq.analysis.studydata import load_study

TASK_LABELS = {"reach": "task 1: reach", "via_point": "task 2: via point", "velocity": "task 3: velocity"}


def _cell(values, scale: float = 1.0, digits: int = 1) -> str:
    values = np.asarray(values, dtype=np.float64)
    if not np.isfinite(values).any():
        return "–"
    # the interval the report gives the same values (a NaN seed, one that never converged, dropped)
    e = S.bootstrap_ci(values, reps=S.DEFAULT_REPS, rng=data_rng(S.DEFAULT_SEED, values))
    return f"{e.value * scale:.{digits}f} [{e.low * scale:.{digits}f}, {e.high * scale:.{digits}f}]"


def strong_rows(strong_dir: Path, fresh_episodes: int = 1000) -> dict[str, dict]:
    """Per task: the strong study's SAC run measured as the report measures it
    (``analysis.peers.sac_measures``), with its number of seeds."""
    study = load_study(Path(strong_dir))
    out = {}
    for (task, variant), run in study.runs.items():
        if variant == "sac":
            out[task] = sac_measures(run, fresh_episodes)
            out[task]["seeds"] = len(out[task]["conv"])
    return out


def summary_markdown(out: Path, strong_dir: Path) -> str:
    peers = peer_results(out)  # conseq report STUDY --peers OUT puts the same in a study's report
    strong = strong_rows(strong_dir)
    lines = [
        "| task | learner | observation | seeds | final training success % | convergence episode "
        "| converged before the last 10% | deterministic, 1,000 fresh episodes % | env steps per agent "
        "| train wall per agent [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task in TASK_LABELS:
        if task in strong:
            s = strong[task]
            lines.append(
                f"| {TASK_LABELS[task]} | **strong recipe (conseq)** | strong recipe's | {s['seeds']} "
                f"| {_cell(s['final'], 100)} | {_cell(s['conv'], digits=0)} | {s['converged']} "
                f"| {_cell(s['fresh'], 100)} | {_cell(s['steps'], digits=0)} | see below |"
            )
        if peers.empty:
            continue
        for (peer, obs), g in peers[peers.task == task].groupby(["peer", "obs"], sort=True):
            conv, episodes = (g[c].to_numpy(np.float64) for c in ("convergence_episode", "episodes"))
            lines.append(
                f"| {TASK_LABELS[task]} | {PEER_LABELS.get(peer, peer)} | {OBS_LABELS.get(obs, obs)} "
                f"| {len(g)} | {_cell(g.final_success, 100)} | {_cell(g.convergence_episode, digits=0)} "
                f"| {_converged(conv, episodes)} "
                f"| {_cell(g.fresh_success, 100)} | {_cell(g.env_steps, digits=0)} "
                f"| {_cell(g.train_wall_s, digits=0)} |"
            )
    return "\n".join(lines)


def _peer(peer: str) -> str:
    """The peer's name without its starting point ("SB3 SAC + HER")."""
    return PEER_LABELS.get(peer, peer).split(" (")[0]


#: The screen's observation (benchmarks/peers.py): the tables and curves read its jobs only.
SCREEN_OBS = "relative"


def _job_rows(out: Path, result_file: str = "result.json") -> pd.DataFrame:
    """One row per finished job of the screen's observation under ``out`` (its ``result_file``:
    result.json on the screening episodes, result_eval<SEED>.json on others), with the job's
    folder; ValueError where there is none."""
    rows = []
    for path in sorted(Path(out).glob(f"*/seed*/{result_file}")):
        row = json.loads(path.read_text())
        if row.get("obs") == SCREEN_OBS:
            rows.append({**row, "folder": str(path.parent)})
    if not rows:
        raise ValueError(f"no finished jobs ({result_file}, observation {SCREEN_OBS!r}) under {str(out)!r}")
    return pd.DataFrame(rows)


def recipe_success(evaluation: Path) -> tuple[str, int, dict[int, float]]:
    """The task, first evaluation episode and per-seed deterministic success of the strong recipe's
    agents in a ``conseq evaluate RUN --json FILE`` file; ValueError for another file."""
    try:
        data = json.loads(Path(evaluation).read_text())
        agents = data["modes"]["deterministic"]["agents"]
        return data["task"], int(data["eval_seed"]), {int(s): a["success"] for s, a in agents.items()}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{str(evaluation)!r} is not a conseq evaluate --json file ({exc})") from None


def _difference(peer: np.ndarray, recipe: np.ndarray) -> str:
    """The peer's mean minus the recipe's in percentage points, with a 95% bootstrap interval that
    resamples each side's seeds independently (their agents are not paired)."""
    band = S.bootstrap_difference_curve(
        np.asarray(peer, dtype=np.float64)[:, None],
        np.asarray(recipe, dtype=np.float64)[:, None],
        rng=data_rng(S.DEFAULT_SEED, np.concatenate([peer, recipe])),
    )
    return f"{100 * band.mean[0]:+.1f} [{100 * band.low[0]:+.1f}, {100 * band.high[0]:+.1f}]"


def screen_markdown(out: Path, result_file: str = "result.json", recipes: tuple[Path, ...] = ()) -> str:
    """The screen as a Markdown table: per task and peer, each configuration and hindsight buffer
    with every seed's deterministic success, their mean (with a 95% bootstrap interval over seeds
    from 3 seeds on), final training success, convergence episode and wall time per job; best mean
    first within a peer. ``recipes``: ``conseq evaluate --json`` files of the strong recipe on the
    same evaluation episodes (several for one task, a study's populations, merge their agents):
    its row, and each peer's difference to it."""
    jobs = _job_rows(out, result_file)
    agents: dict[str, dict[int, float]] = {}
    for path in recipes:
        task, eval_seed, success = recipe_success(path)
        if eval_seed not in set(jobs.eval_seed):
            raise ValueError(f"{str(path)!r} evaluates from episode seed {eval_seed}, the jobs do not")
        shared = set(success) & set(agents.get(task, {}))
        if shared:
            raise ValueError(f"{str(path)!r} evaluates seeds {sorted(shared)} of {task} a second time")
        agents.setdefault(task, {}).update(success)
    recipe = {task: (sorted(s), np.array([s[k] for k in sorted(s)])) for task, s in agents.items()}
    lines = [
        "| task | peer | configuration | hindsight buffer | seeds "
        "| deterministic, 1,000 episodes, per seed % | mean % | final training success % "
        "| converged at episode | wall per job [s] |" + (" vs the strong recipe, pp |" if recipe else ""),
        "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if recipe else ""),
    ]
    for task, (seeds, values) in recipe.items():
        lines.append(
            f"| {TASK_LABELS[task]} | **strong recipe (conseq)** | shipped | | "
            f"{', '.join(str(s) for s in seeds)} | {' / '.join(f'{100 * v:.1f}' for v in values)} "
            f"| {_cell(values, 100)} | | | | |"
        )
    keys = ["task", "peer", "config", "her_semantics"]
    groups = jobs.groupby(keys, sort=False)
    table = groups.agg(mean=("fresh_success", "mean")).reset_index()
    table["task_order"] = table.task.map({t: i for i, t in enumerate(TASK_LABELS)})
    table = table.sort_values(["task_order", "peer", "mean"], ascending=[True, True, False])
    for row in table.itertuples():
        g = groups.get_group(tuple(getattr(row, k) for k in keys)).sort_values("seed")
        buffer = {"terminating": "termination recomputed", "stored": "SB3's"}.get(row.her_semantics, "none")
        conv = " / ".join(
            "–" if c is None or not np.isfinite(c) else f"{c:.0f}" for c in g.convergence_episode
        )
        per_seed = " / ".join(f"{100 * v:.1f}" for v in g.fresh_success)
        mean = _cell(g.fresh_success, 100) if len(g) >= 3 else f"{100 * row.mean:.1f}"
        lines.append(
            f"| {TASK_LABELS[row.task]} | {_peer(row.peer)} | {row.config} | {buffer} "
            f"| {', '.join(str(s) for s in g.seed)} | {per_seed} "
            f"| {mean} | {' / '.join(f'{100 * v:.0f}' for v in g.final_success)} | {conv} "
            f"| {g.train_wall_s.mean():.0f} |"
            + (f" {_difference(g.fresh_success.to_numpy(), recipe[row.task][1])} |"
               if row.task in recipe else (" |" if recipe else ""))
        )  # fmt: skip
    return "\n".join(lines)


def learning_curves(
    out: Path, task: str, picks: list[tuple[str, str, str]], strong_runs: tuple[Path, ...], png: Path,
    result_file: str = "result.json", episodes_file: str = "episodes.parquet", window: int = 50,
) -> None:  # fmt: skip
    """One figure for ``task``: the training success (rolling over ``window`` episodes; the mean
    over seeds, the band from the lowest to the highest seed) of each picked peer configuration
    ``(peer, config, her_semantics)`` under ``out`` and of the strong recipe's runs ``strong_runs``
    (run directories with their episodes.parquet: a study's populations of the task, their agents
    pooled), against the training episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    jobs = _job_rows(out, result_file)
    for strong_run in strong_runs:
        config = Path(strong_run) / "config.json"
        if not config.is_file():
            raise ValueError(f"--strong-run {str(strong_run)!r} is not a finished run (no config.json)")
        if json.loads(config.read_text()).get("task") != task:
            raise ValueError(f"--strong-run {str(strong_run)!r} is not a run of {task}")
    curves = {}
    for peer, config, her in picks:
        g = jobs[
            (jobs.task == task) & (jobs.peer == peer) & (jobs.config == config) & (jobs.her_semantics == her)
        ]
        if g.empty:
            raise ValueError(f"no finished {peer} {config} ({her}) jobs on {task} under {out}")
        runs = [pd.read_parquet(Path(f) / episodes_file).success.to_numpy() for f in g.folder]
        seeds = ", ".join(str(s) for s in g.seed)
        buffer = {"terminating": ", termination recomputed", "stored": ", SB3's buffer"}.get(her, "")
        curves[f"{_peer(peer)}: {config}{buffer} (seeds {seeds})"] = runs
    if strong_runs:
        frames = [pd.read_parquet(Path(r) / "episodes.parquet") for r in strong_runs]
        if sum(f.seed.nunique() for f in frames) != len(set().union(*(set(f.seed) for f in frames))):
            raise ValueError("the --strong-run runs share a seed")
        frame = pd.concat(frames)
        runs = [s.sort_values("episode").is_success.to_numpy(np.float64) for _, s in frame.groupby("seed")]
        seeds = ", ".join(str(s) for s in sorted(frame.seed.unique()))
        curves[f"strong recipe, conseq (seeds {seeds})"] = runs
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, runs in curves.items():
        length = min(len(r) for r in runs)
        stack = np.stack([S.rolling_mean(r[:length], window) for r in runs])
        x = np.arange(1, length + 1)
        (line,) = ax.plot(x, stack.mean(axis=0), label=label)
        ax.fill_between(x, stack.min(axis=0), stack.max(axis=0), color=line.get_color(), alpha=0.15)
    ax.set_xlabel("training episode")
    ax.set_ylabel(f"training success, last {window} episodes")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{TASK_LABELS[task]}: learning curves (mean over seeds, band: lowest to highest seed)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)
