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


def _rank(stem: str) -> int:
    """Position in ORDER; a variant such as ``train_stacked_threads1-2_v3`` sits right after its
    family's section; anything else goes last."""
    matches = [i for i, name in enumerate(ORDER) if stem == name or stem.startswith(name + "_")]
    return max(matches, default=len(ORDER))


def main() -> None:
    sections = sorted((ROOT / "benchmarks" / "results").glob("*.md"))
    sections.sort(key=lambda p: (_rank(p.stem), p.stem))
    parts = [HEADER] + [p.read_text().strip() + "\n" for p in sections]
    (ROOT / "BENCHMARKS.md").write_text("\n".join(parts))
    print(f"wrote BENCHMARKS.md from {len(sections)} sections")


if __name__ == "__main__":
    main()
