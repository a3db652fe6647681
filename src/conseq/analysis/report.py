"""The study report: the thesis's figures and tables (section 4, Appendix D) from several seeds.

:func:`build_report` reads a study directory (``study.json``, ``runs/<name>/`` run directories
written by :mod:`conseq.run.train`, optional ``approx/<model>/`` approximator outputs) and writes

* ``report/report.md`` and ``report/index.html`` (the same content; the page references the PNGs),
* ``report/figures/*.png`` (see :data:`conseq.analysis.figures.FIGURES`),
* ``report/summary.csv`` (every number of every table, long format: table, task, variant, metric,
  value, low, high, n).

Statistics are over seeds (one agent per seed): means with 95% percentile-bootstrap intervals,
interquartile means and probabilities of improvement over SAC (see :mod:`conseq.analysis.stats`
and ``docs/report.md``). All files are written atomically.

The study is read by :mod:`conseq.analysis.studydata`, its tables and figures are computed by
:mod:`conseq.analysis.tables` and :mod:`conseq.analysis.figures` (from the per-seed measures of
:mod:`conseq.analysis.measures`) into a :class:`~conseq.analysis.reportparts.ReportParts`; this
module runs them and assembles the Markdown page, the HTML page and the summary.
"""

from __future__ import annotations

import html
import io
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd

from conseq.analysis import metrics
from conseq.analysis import stats as S
from conseq.analysis.action_spaces import fig_action_space, table_action_space
from conseq.analysis.figures import FIGURES
from conseq.analysis.fresh import table_fresh
from conseq.analysis.peers import table_peers
from conseq.analysis.physics import table_physics
from conseq.analysis.recipe import fig_recipe, table_recipe
from conseq.analysis.reportparts import ReportParts
from conseq.analysis.studydata import StudyData, StudyError, load_study
from conseq.analysis.tables import TABLES
from conseq.run.rundir import atomic_write
from conseq.run.storage import join, open_storage

_CSS = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; max-width: 1200px;
       margin: 2em auto;
       padding: 0 1em; color: #222; line-height: 1.45; }
table { border-collapse: collapse; margin: 1em 0 2em; font-size: 0.92em; }
caption { caption-side: top; text-align: left; padding-bottom: 0.4em; max-width: 1100px; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: left; }
th { background: #f2f2f2; }
figure { margin: 1.5em 0 2.5em; }
figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.92em; color: #333; max-width: 1100px; }
code { background: #f5f5f5; padding: 0 0.2em; }
"""


def _study_summary(study: StudyData, location: str) -> str:
    seeds = sorted({s for run in study.runs.values() for s in run.seeds})
    preset = study.meta.get("preset", {})
    name = preset.get("name") if isinstance(preset, dict) else None
    commits = sorted(
        {str(r.config.get("git_commit")) for r in study.runs.values() if r.config.get("git_commit")}
    )
    backend = sorted({str(r.config.get("backend", "?")) for r in study.runs.values()})
    parts = [
        f"Study directory: `{location}`" + (f" (preset `{name}`)" if name else "") + ".",
        f"{len(study.runs)} runs over tasks {', '.join(study.tasks)}; seeds {', '.join(map(str, seeds))} "
        f"({len(seeds)} per run at most); backend {', '.join(backend)}.",
    ]
    if commits:
        parts.append("Code commit(s) of the runs: " + ", ".join(f"`{c[:12]}`" for c in commits) + ".")
    return " ".join(parts)


def _write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


#: Fresh episodes per agent (and for the planner) of the fresh-episode table.
FRESH_EPISODES = 200

#: The report's tables in the order they are computed (then the figures).
REPORT_TABLES = (*TABLES, table_recipe, table_action_space, table_fresh, table_physics, table_peers)

#: Tables that make up the section "Solving the tasks" (the rest go under "Tables").
SOLVING_TABLES = ("table-recipe",)


def build_report(
    study_dir: Path,
    out_dir: Path | None = None,
    reps: int = S.DEFAULT_REPS,
    seed: int = S.DEFAULT_SEED,
    fresh_episodes: int = FRESH_EPISODES,
    physics_episodes: int = 0,
    peers_dir: Path | None = None,
    location: str | None = None,
) -> Path:
    """Write the report of the study in ``study_dir`` (to ``study_dir/report`` unless ``out_dir``);
    returns the path of ``report.md``. ``fresh_episodes``: episodes per agent of the fresh-episode
    table (0: none); ``physics_episodes``: those of the physics table (MuJoCo settle and dynamic;
    0, the default: none); ``peers_dir``: the head-to-head's results (benchmarks/peers.py) for the
    table "Against the field's recipes" (None: none); ``location``: the study's place as the report
    names it (default: ``study_dir``; a storage URI where it was read from a copy). Raises
    :class:`StudyError` when there is no study (and :class:`conseq.analysis.peers.PeersError` for a
    peers directory without results)."""
    study = load_study(Path(study_dir))
    out = Path(out_dir) if out_dir is not None else Path(study_dir) / "report"
    (out / "figures").mkdir(parents=True, exist_ok=True)
    b = ReportParts(study, out, reps, seed, fresh_episodes, physics_episodes, peers_dir)
    for step in (*REPORT_TABLES, *FIGURES, fig_recipe, fig_action_space):
        step(b)
    created = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    intro = (
        _study_summary(study, location or str(study_dir))
        + " Every number is over seeds (one agent per seed): the mean with a 95% "
        f"percentile-bootstrap interval ({reps} resamples) in brackets; success rate = the final "
        "success rate, "
        "the mean success over the last 10% of a seed's episodes; convergence = the first episode from which "
        f"the rolling success rate (window {metrics.SUCCESS_WINDOW}) stays at or above 95% of the final rate "
        "(seeds with a final rate of 0 have none and are left out of its mean). See docs/report.md."
    )
    notes = [*study.problems, *[f"not produced — {s}" for s in b.skipped]]
    tables = {t.key: t for t in b.tables}
    order = [
        "table-thesis",
        "table-4-1",
        "table-4-2",
        "table-iqm",
        "table-blocks",
        "table-target",
        "table-brownian",
        "table-action-space",
        "table-selection",
        "table-fresh",
        "table-physics",
        "table-peers",
        "runs",
    ]
    ordered = [tables[k] for k in order if k in tables]
    solving = [tables[k] for k in SOLVING_TABLES if k in tables]

    md = [f"# Study report: {study.root.name}", "", f"Generated {created}.", "", intro, ""]
    if notes:
        md += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    if solving:
        md += ["## Solving the tasks", ""]
        for t in solving:
            md += [t.markdown(), ""]
    md += ["## Tables", ""]
    for t in ordered:
        md += [t.markdown(), ""]
    md += ["## Figures", ""]
    for f in b.figures:
        md += [f"### {f.title}", "", f"![{f.title}](figures/{f.file})", "", f.caption, ""]
    _write_text(out / "report.md", "\n".join(md))

    page = io.StringIO()
    page.write(
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>Study report: "
        f"{html.escape(study.root.name)}</title><style>{_CSS}</style></head><body>"
    )
    page.write(
        f"<h1>Study report: {html.escape(study.root.name)}</h1><p>Generated {created}.</p>"
        f"<p>{html.escape(intro)}</p>"
    )
    if notes:
        page.write("<h2>Notes</h2><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>")
    if solving:
        page.write("<h2>Solving the tasks</h2>" + "".join(t.html() for t in solving))
    page.write("<h2>Tables</h2>" + "".join(t.html() for t in ordered))
    page.write("<h2>Figures</h2>")
    for f in b.figures:
        page.write(
            f'<figure id="{f.key}"><h3>{html.escape(f.title)}</h3><img src="figures/{f.file}" '
            f'alt="{html.escape(f.title)}"><figcaption>{html.escape(f.caption)}</figcaption></figure>'
        )
    page.write("</body></html>\n")
    _write_text(out / "index.html", page.getvalue())

    summary = pd.DataFrame(
        b.summary, columns=["table", "task", "variant", "metric", "value", "low", "high", "n"]
    )
    atomic_write(out / "summary.csv", lambda tmp: summary.to_csv(tmp, index=False))
    return out / "report.md"


def report_contents(report_md: Path) -> dict[str, list[str]]:
    """The tables (titles) and figure files a written report holds (for tests and tools)."""
    text = Path(report_md).read_text(encoding="utf-8")
    tables = [line.split("**")[1].rstrip(".") for line in text.splitlines() if line.startswith("**")]
    figures = [line.split("(figures/")[1].rstrip(")") for line in text.splitlines() if "](figures/" in line]
    return {"tables": tables, "figures": figures}


__all__ = ["StudyError", "build_report", "load_study", "report_contents"]


def build_study_report(study_dir: str | Path, out_dir: str | Path | None = None, **options: Any) -> str:
    """Write the report of the study at ``study_dir`` (a path or a storage URI) to ``out_dir``
    (default: its ``report/``); returns the location of ``report.md``. Storage that is not a
    local directory is read from a temporary copy (without the runs' checkpoints, which the report
    does not read) and written back from one. ``options``: those of
    :func:`build_report`; it raises StudyError where there is no study."""
    import tempfile

    store = open_storage(study_dir)
    target = open_storage(out_dir) if out_dir is not None else store.child("report")
    with tempfile.TemporaryDirectory(prefix="conseq-report-") as tmp:
        source = store.local
        if source is None:
            source = Path(tmp) / "study"
            store.download("", source, skip=("checkpoint.pt",))
        out = target.local or Path(tmp) / "report"
        path = build_report(source, out_dir=out, location=store.location, **options)
        if target.local is not None:
            return str(path)
        for name in sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()):
            target.upload(out / name, name)
        return join(target.location, path.name)
