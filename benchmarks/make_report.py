"""Concatenate the per-benchmark sections in ``benchmarks/results/*.md`` into BENCHMARKS.md."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ORDER = ("env", "update", "bench_train", "train_stacked", "ray", "reproduce")

HEADER = """# Benchmarks

Measured numbers only; each section is written by the script named in it and regenerated with
`nox -s bench` (which runs `benchmarks/bench_*.py` and then this file). The `reproduce` section
comes from `uavsearch reproduce all --scale quick` (`figures/reproduce_timing.json`).
Goals come from the project issues; where a goal is missed the section says so.
"""


def main() -> None:
    sections = sorted((ROOT / "benchmarks" / "results").glob("*.md"))
    rank = {name: i for i, name in enumerate(ORDER)}
    sections.sort(key=lambda p: (rank.get(p.stem, len(ORDER)), p.stem))
    parts = [HEADER] + [p.read_text().strip() + "\n" for p in sections]
    (ROOT / "BENCHMARKS.md").write_text("\n".join(parts))
    print(f"wrote BENCHMARKS.md from {len(sections)} sections")


if __name__ == "__main__":
    main()
