"""The bad-input table of ``docs/bad_input.md``: every row is run through the console entry
point here and must end in exactly that one line on stderr, exit status 2 and nothing written.

Regenerate the document after changing a message:
``UAVSEARCH_WRITE_DOCS=1 python -m pytest tests/test_bad_input.py``.
"""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from uavsearch.cli import main

DOC = Path(__file__).resolve().parents[1] / "docs" / "bad_input.md"
REPO = Path(__file__).resolve().parents[1]

#: (what is wrong, the command line after ``uavsearch``); run in an empty folder holding only
#: ``a-file`` (a plain file)
CASES = [
    ("unknown option", "simulate --bogus"),
    ("not a number", "simulate --pairs abc"),
    ("unknown command", "simulte"),
    ("pair count out of range", "simulate --pairs 9"),
    ("pair count out of range", "bound --pairs 99"),
    ("unknown baseline", "simulate --policy smart"),
    ("accuracy out of range", "simulate --detection-accuracy 1.5"),
    ("jammer power out of range", "simulate --jammer-power-w 1e308"),
    ("negative jammer power", "simulate --jammer-power-w -1"),
    ("negative seed", "simulate --seed -3"),
    ("seed past the largest", "simulate --seed 2147483647 --episodes 2"),
    ("no episodes", "simulate --episodes 0"),
    ("unknown preset", "simulate --preset huge"),
    ("slot length not positive", "bound --mean-slot-s 0"),
    ("infinite mission time", "bound --mission-time-s inf"),
    ("unknown algorithm", "train --algo ma_ppo"),
    ("unknown recipe", "train --algo ma_sd3 --recipe v9"),
    ("unknown learner field", "train --algo ma_sd3 --set colour=red"),
    ("learner value out of range", "train --algo ma_sd3 --set gamma=2"),
    ("unknown scale", "train --algo ma_sd3 --scale huge"),
    ("beta out of range", "train --algo ma_sd3 --beta 0"),
    ("beta for a non-SD3 learner", "train --algo ma_td3 --beta 2"),
    ("a setting the learner does not use", "train --algo ma_td3 --set softmax_beta=5"),
    ("negative seed", "train --algo ma_sd3 --seed -1"),
    ("seed above the largest", "train --algo ma_td3 --seeds 2147483646-2147483648"),
    ("episodes above the largest", "train --algo ma_td3 --episodes 2000000000"),
    ("tuned settings for a baseline", "train --algo greedy --tuned"),
    ("no tuned settings at that scale", "train --algo ma_td3 --scale smoke --recipe v3 --tuned"),
    (
        "ASHA grace above the budget",
        "tune --algo ma_td3 --scale smoke --scheduler asha --budget 4 --grace 9",
    ),
    ("tuning on reporting seeds", "tune --algo ma_td3 --scale smoke --seeds 0-2"),
    ("ASHA grace without ASHA", "tune --algo ma_td3 --scale smoke --scheduler fifo --grace 1"),
    (
        "ASHA grace before the first evaluation",
        "tune --algo ma_td3 --scale smoke --scheduler asha --budget 40 --eval-every 10 --grace 5",
    ),
    ("no trials at once", "tune --algo ma_td3 --scale smoke --max-concurrent 0"),
    ("negative search seed", "tune --algo ma_td3 --scale smoke --search-seed -1"),
    ("tuning seed above the largest", "tune --algo ma_td3 --scale smoke --seeds 4294967296"),
    (
        "tuning budget above the largest",
        "tune --algo ma_td3 --scale smoke --budget 3000000000 --seeds 100 --out t.toml",
    ),
    ("ablation seed above the largest", "ablation --algo ma_td3 --seeds 2147483648"),
    ("a learner listed twice", "tune --algo ma_td3,ma_td3 --scale smoke"),
    ("no evaluations", "tune --algo ma_td3 --scale smoke --eval-every 0"),
    ("NaN beta", "train --algo ma_sd3 --beta nan"),
    ("env-step floor for a baseline", "train --algo greedy --min-env-steps 100"),
    ("env-step floor for a gym task", "train --algo sd3 --task gym:Pendulum-v1 --min-env-steps 9"),
    ("NaN jammer power", "train --algo ma_sd3 --jammer-power-w nan"),
    ("episodes for a gym task", "train --algo sd3 --task gym:Pendulum-v1 --episodes 3"),
    ("env learner on a gym task", "train --algo ma_sd3 --task gym:Pendulum-v1"),
    ("unknown device", "train --algo ma_sd3 --device tpu"),
    ("no threads", "train --algo ma_sd3 --threads 0"),
    ("threads above the largest", "train --algo ma_sd3 --threads 99999"),
    ("empty results path", "train --algo greedy --results ''"),
    ("empty results path", "sweep spec.toml --results="),
    ("results folder is a file", "train --algo greedy --results a-file"),
    ("no such results folder", "results --results missing"),
    ("no results folder given", "results"),
    ("unknown scale without a spec", "results --results missing --scale huge"),
    ("a scale without a spec", "results --results missing --scale smoke"),
    ("several at once, serially", "sweep missing.toml --backend serial --max-concurrent 3"),
    ("unknown figure", "figure nosuch --results missing"),
    ("no such results folder", "figure accuracy --results missing --out figs"),
    ("--seed on a sweep figure", "figure accuracy --results missing --seed 1"),
    ("output folder is a file", "figure accuracy --results missing --out a-file"),
    ("no such results folder", "claims --results missing --out figs"),
    ("results folder is a file", "figure accuracy --results a-file --out figs"),
    ("no such spec folder", "claims --results missing --out figs --sweeps nosuch"),
    ("ablation of the recipe-free baseline", "ablation --algo ma_td3 --recipe paper"),
    ("unknown search algorithm", "tune --algo ma_td3 --scale smoke --search bayes"),
    ("tuned-settings file is not one", "tune --algo ma_td3 --scale smoke --out a-file"),
    ("results folder is a file, dry run", "reproduce accuracy --results a-file --dry-run"),
    ("no such spec file", "sweep missing.toml"),
    ("unknown backend", "sweep missing.toml --backend nope"),
    ("unknown device, dry run", "sweep missing.toml --device tpu --dry-run"),
    ("auto device on a cluster", "sweep missing.toml --device auto --address auto --dry-run"),
    ("unknown reproduce device", "reproduce accuracy --device tpu --dry-run"),
    ("reproduce on a cluster, serially", "reproduce accuracy --backend serial --address auto"),
    ("unknown ablation device", "ablation --algo ma_td3 --device tpu"),
    ("no connect time, dry run", "sweep missing.toml --connect-timeout 0 --dry-run"),
    ("cluster size without a dry run", "sweep missing.toml --nodes 8"),
    ("cluster size without a dry run", "reproduce accuracy --nodes 8 --results res --out figs"),
    ("unknown reproduce target", "reproduce everything --results res --out figs"),
    ("unknown scale", "reproduce accuracy --scale huge --results res --out figs"),
]


def run_case(args: str, cwd: Path) -> tuple[int, list[str], list[str]]:
    """(exit status, stderr lines, files created) of ``uavsearch ARGS`` run in ``cwd``."""
    runner = CliRunner()
    before = set(cwd.iterdir())
    old_argv, old_cwd = sys.argv, os.getcwd()
    code = 0
    with runner.isolation() as (stdout, stderr, *_):
        sys.argv = ["uavsearch", *shlex.split(args)]
        os.chdir(cwd)
        try:
            main()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        finally:
            sys.argv = old_argv
            os.chdir(old_cwd)
        err = stderr.getvalue().decode()
    created = sorted(str(p.relative_to(cwd)) for p in set(cwd.iterdir()) - before)
    lines = [
        line.replace(str(REPO), "<repo>").replace(
            os.environ.get("UAVSEARCH_TUNED_DIR", "\0"), "<tuned>"
        )
        for line in err.splitlines()
        if line.strip()
    ]
    return code, lines, created


def render_table(rows: list[tuple[str, str, str]]) -> str:
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    lines = [
        "# Bad input and what uavsearch answers",
        "",
        "Every bad input ends in one line on stderr that names the option as typed (or the",
        "spec file key) and the allowed values, exit status 2, and nothing written. This table",
        "is generated and checked by `tests/test_bad_input.py`, which runs each command through",
        "the console entry point in an empty folder (holding only a plain file `a-file`);",
        "`<repo>` stands for the checkout, `<tuned>` for the folder of tuned settings in use",
        "(`sweeps/tuned/` unless `UAVSEARCH_TUNED_DIR` says otherwise). Other errors: exit 1 means the work ran but some of",
        "it failed (a diverged run, failed cells, a figure that could not be drawn), 130 an",
        "interruption (Ctrl-C; re-run the same command to resume).",
        "",
        "| input | `uavsearch ...` | message (exit status 2) |",
        "|---|---|---|",
    ]
    lines += [f"| {cell(what)} | `{cell(args)}` | `{cell(msg)}` |" for what, args, msg in rows]
    return "\n".join(lines) + "\n"


@pytest.fixture
def committed_tuned_files(tmp_path_factory, monkeypatch):
    """Only the committed tuned settings (``sweeps/tuned/quick.toml``) in use: a local
    ``uavsearch tune`` run writes ``sweeps/tuned/<scale>.toml`` beside them, which would change
    what ``--tuned`` finds."""
    folder = tmp_path_factory.mktemp("tuned")
    (folder / "quick.toml").write_bytes((REPO / "sweeps" / "tuned" / "quick.toml").read_bytes())
    monkeypatch.setenv("UAVSEARCH_TUNED_DIR", str(folder))
    return folder


def test_every_bad_input_gives_its_documented_line(tmp_path, committed_tuned_files):
    rows = []
    problems = []
    for what, args in CASES:
        work = tmp_path / f"case{len(rows)}"
        work.mkdir()
        (work / "a-file").write_text("x")
        code, lines, created = run_case(args, work)
        if code != 2 or len(lines) != 1 or not lines[0].startswith("error: ") or created:
            problems.append(f"{args}: exit {code}, stderr {lines}, created {created}")
        rows.append((what, args, lines[0] if lines else ""))
    assert not problems, "\n".join(problems)
    table = render_table(rows)
    if os.environ.get("UAVSEARCH_WRITE_DOCS"):
        DOC.write_text(table)
    assert DOC.read_text() == table, (
        "docs/bad_input.md is out of date: UAVSEARCH_WRITE_DOCS=1 pytest tests/test_bad_input.py"
    )


@pytest.mark.parametrize(
    ("args", "option"),
    [
        ("simulate --pairs 9", "--pairs"),
        ("train --algo ma_sd3 --beta 0", "--beta"),  # the library field: learner:softmax_beta
        ("train --algo ma_ppo", "--algo"),  # the library field: algorithm
        ("train --algo ma_sd3 --eval-every 0", "--eval-every"),
        ("results --results missing", "--results"),
    ],
)
def test_the_option_is_named_as_typed(args, option, tmp_path):
    code, lines, _ = run_case(args, tmp_path)
    assert code == 2 and lines[0].startswith(f"error: {option}: "), lines
