"""nox sessions: ``nox -s tests`` (default), ``lint``, ``typecheck``, ``slow``, ``bench``, ``figures``.

Every session installs the package with the exact versions of ``constraints.txt``.
"""

from __future__ import annotations

import nox

nox.options.sessions = ["tests", "lint", "typecheck"]
nox.options.reuse_existing_virtualenvs = True

PYTHON = "3.11"


def _install(session: nox.Session, extras: str = "test") -> None:
    session.install("-c", "constraints.txt", "-e", f".[{extras}]")


@nox.session(python=PYTHON)
def tests(session: nox.Session) -> None:
    """The default, fast test suite (what CI runs: two workers, one per test file)."""
    _install(session)
    session.run("pytest", "-q", "-n", "2", "--dist", "loadfile", *session.posargs)


@nox.session(python=PYTHON)
def slow(session: nox.Session) -> None:
    """Learning-quality checks: Pendulum thresholds, cooperative game, MA-SD3 vs random."""
    _install(session)
    session.run("pytest", "-q", "-m", "slow", *session.posargs)


@nox.session(python=PYTHON)
def lint(session: nox.Session) -> None:
    """ruff lint and format check."""
    session.install("-c", "constraints.txt", "ruff")
    session.run("ruff", "check", "uavsearch", "tests", "benchmarks", "noxfile.py")
    session.run("ruff", "format", "--check", "uavsearch", "tests", "benchmarks", "noxfile.py")


@nox.session(python=PYTHON)
def typecheck(session: nox.Session) -> None:
    """mypy on the package."""
    _install(session, "test,dev")
    session.run("mypy")


@nox.session(python=PYTHON)
def bench(session: nox.Session) -> None:
    """Environment, learner-update, training, stacked-seeds, Ray-overhead and sweep-stack
    benchmarks, the reproduction goal from the committed results, update cost vs stack size;
    rewrites BENCHMARKS.md."""
    _install(session, "test,bench")
    scripts = (
        "bench_env.py",
        "bench_update.py",
        "bench_update_costs.py",
        "bench_train.py",
        "bench_ray.py",
        "bench_stacks.py",
        "warmup_lengths.py",
    )
    for script in scripts:  # bench_stacks: the dry run's calibration (~13 min on 2 cores)
        session.run("python", f"benchmarks/{script}")
    # issue 9's goal: 10 seeds as two 5-seed stacks vs 10 sequential runs, every learner but
    # MA-SD3-TP (whose 85 episodes are ~13 s of work), 3 repeats round-robin (~54 min)
    session.run(
        "python", "benchmarks/bench_train.py", "--stacked",
        "--algos", "ma_sd3,ma_td3,ma_ddpg,sd3_joint", "--recipe", "v3", "--tuned",
        "--episodes", "85", "--split", "2", "--repeats", "3", "--label", "repeats3",
    )  # fmt: skip
    # the reference cells retimed, and the paper-scale check of the cost model (~15 min)
    session.run("python", "benchmarks/bench_reference.py", "--paper-check")
    session.run("python", "benchmarks/reproduce_goal.py")  # from the committed results
    session.run("python", "benchmarks/roofline.py")  # the reproduction's update FLOPs at peak
    session.run("python", "benchmarks/paper_estimate.py")  # the paper scale, by the cost model
    # stack size vs update cost, weighted by reproduce_goal.json; torch.compile at S = 10
    session.run("python", "benchmarks/bench_stack_size.py", "--compile", "10")
    session.run("python", "benchmarks/make_report.py")


@nox.session(python=PYTHON)
def figures(session: nox.Session) -> None:
    """Reproduce every figure at quick scale (the README's main job)."""
    _install(session)
    session.run("uavsearch", "reproduce", "all", "--scale", "quick", *session.posargs)
