"""The held-out seeds stay held out: no preset and no command the docs cite screens on them."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from conseq.deploy.evaluation import FRESH_SEED, HELD_OUT_SEED, HELD_OUT_TRAINING_SEEDS, RANGE
from conseq.run.config import TrainConfig as Config

ROOT = Path(__file__).resolve().parents[1]
HELD_OUT = range(HELD_OUT_SEED, HELD_OUT_SEED + RANGE)
#: Where seeds are cited: the docs, the README, the benchmark scripts, the presets and configs.
SOURCES = [
    ROOT / "README.md",
    *sorted((ROOT / "docs").rglob("*.md")),
    *sorted((ROOT / "benchmarks").rglob("*.py")),
    *sorted((ROOT / "src" / "conseq" / "presets").glob("*.toml")),
    *sorted((ROOT / "src" / "conseq" / "configs").glob("*.toml")),
]
NUMBER = r"(\d[\d_,]*\d|\d)"


def _int(text: str) -> int:
    return int(text.replace(",", "").replace("_", ""))


def _seed_ranges(text: str) -> list[range]:
    """The training seeds of every ``--seeds A-B`` / ``--seeds A,B`` / ``seeds = "A-B"`` in text."""
    out = []
    for spec in re.findall(r"(?:--seeds\s+|seeds\s*=\s*[\"'])(\d[\d,\-]*)", text):
        for part in spec.strip(",-").split(","):
            lo, _, hi = part.partition("-")
            out.append(range(int(lo), int(hi or lo) + 1))
    return out


def _episode_seeds(text: str) -> list[int]:
    """The first episode seed of every ``--eval-seed N``, ``--seed N`` and ``eval_seed = N``."""
    return [_int(n) for n in re.findall(rf"(?:--eval-seed|--seed|eval_seed\s*=)\s*{NUMBER}", text)]


def test_the_ranges_are_disjoint():
    assert FRESH_SEED + RANGE <= HELD_OUT_SEED
    default_eval = Config().eval_seed
    assert not set(range(default_eval, default_eval + RANGE)) & set(HELD_OUT)
    assert min(HELD_OUT_TRAINING_SEEDS) > 14


def test_presets_screen_on_screening_seeds_only():
    for path in sorted((ROOT / "src" / "conseq" / "presets").glob("*.toml")):
        for seeds in _seed_ranges(path.read_text()):
            assert max(seeds) <= 9, (path.name, seeds)
        preset = tomllib.loads(path.read_text())
        assert preset.get("train", {}).get("eval_seed", Config().eval_seed) not in HELD_OUT, path.name


def test_every_cited_episode_range_is_the_held_out_one_or_misses_it():
    """A cited first episode is either the held-out range's own start (a final number) or a
    range of a million episodes that does not reach into it."""
    cited = 0
    for path in SOURCES:
        for seed in _episode_seeds(path.read_text()):
            cited += 1
            overlaps = seed < HELD_OUT.stop and seed + RANGE > HELD_OUT.start
            assert seed == HELD_OUT_SEED or not overlaps, (path.relative_to(ROOT), seed)
    assert cited > 10  # the scan finds the docs' commands


def test_cited_training_seeds_are_screening_confirmation_or_held_out():
    allowed = set(range(0, 15)) | set(HELD_OUT_TRAINING_SEEDS)
    for path in SOURCES:
        for seeds in _seed_ranges(path.read_text()):
            assert set(seeds) <= allowed, (path.relative_to(ROOT), seeds)
