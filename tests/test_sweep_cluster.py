"""A two-node Ray cluster on this machine: a head started by the test, a second node joined
with ``ray start --address``; ``uavsearch sweep --address`` splits one cell's stack of seeds to
fill the cluster's two trial slots and places the halves on both nodes."""

from __future__ import annotations

import secrets
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from test_sweep import _free_port, _kill_group, _pythonpath_env, _spec, _table

from uavsearch import results, sweep

# One cell of 4 seeds: one stack, split into two of 2 seeds for the two 1-CPU nodes
# (sweep.fill_workers). 24 episodes: a stack runs ~15 s, longer than a trial actor takes to start on the second node
# under load (with 12, ~4 s, Tune sometimes ran the second stack on the head's reused actor)
SPEC = """
name = "two_nodes"
algorithms = ["ma_sd3"]
seeds = 4
[scenario]
pairs = 2
detection_accuracy = 0.3
[scales.smoke]
run.budget = 24
run.eval_every = 6
run.eval_episodes = 1
"""


def _ray_node(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    ray_exe = str(Path(sys.executable).with_name("ray"))
    with log.open("wb") as handle:
        return subprocess.Popen(
            [ray_exe, "start", "--node-ip-address=127.0.0.1", "--num-cpus=1",
             f"--dashboard-agent-listen-port={_free_port()}",
             f"--metrics-export-port={_free_port()}", "--disable-usage-stats", "--block",
             *args],
            env=env, start_new_session=True, stdout=handle, stderr=subprocess.STDOUT,
        )  # fmt: skip


def _wait_started(proc: subprocess.Popen, log: Path, deadline_s: float = 90) -> None:
    deadline = time.monotonic() + deadline_s
    while "Ray runtime started" not in log.read_text() and time.monotonic() < deadline:
        assert proc.poll() is None, log.read_text()
        time.sleep(0.2)
    assert "Ray runtime started" in log.read_text(), log.read_text()


def _wait_both_nodes_schedulable(port: int, env: dict[str, str], deadline_s: float = 120) -> None:
    """Until two 1-CPU tasks submitted together run on two different nodes: a node that printed
    "Ray runtime started", or even one whose CPU the cluster already reports, may not accept
    work yet, and a sweep started then runs every stack on the head (seen twice under load)."""
    probe = (
        f"import time, ray; ray.init(address='127.0.0.1:{port}', logging_level='ERROR')\n"
        "@ray.remote(num_cpus=1)\n"
        "def node():\n"
        "    time.sleep(3.0)\n"
        "    return ray.get_runtime_context().get_node_id()\n"
        "print(len(set(ray.get([node.remote(), node.remote()]))))"
    )
    deadline, seen = time.monotonic() + deadline_s, ""
    while time.monotonic() < deadline:
        done = subprocess.run(
            [sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=90
        )
        seen = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else done.stderr
        if seen == "2":
            return
        time.sleep(1.0)
    raise AssertionError(f"two tasks never ran on two nodes at once (last: {seen!r})")


@pytest.mark.ray
def test_stacks_are_placed_on_both_nodes_of_a_two_node_cluster(tmp_path):
    spec, path = _spec(tmp_path, SPEC, "two_nodes.toml")
    port = _free_port()
    env = _pythonpath_env(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=secrets.token_hex(32))
    head_log, worker_log = tmp_path / "head.log", tmp_path / "worker.log"
    head = _ray_node(["--head", f"--port={port}", "--include-dashboard=false"], env, head_log)
    worker = None
    try:
        _wait_started(head, head_log)
        worker = _ray_node([f"--address=127.0.0.1:{port}"], env, worker_log)
        _wait_started(worker, worker_log)
        _wait_both_nodes_schedulable(port, env)  # before the sweep starts
        out = tmp_path / "res"
        cmd = [sys.executable, "-c", "from uavsearch.cli import main; main()", "sweep",
               str(path), "--scale", "smoke", "--results", str(out), "--address",
               f"127.0.0.1:{port}", "--cpus-per-trial", "1", "--quiet"]  # fmt: skip
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stdout + done.stderr
        assert "4 finished now" in done.stdout
    finally:
        for proc in (worker, head):
            if proc is not None:
                _kill_group(proc)
    parts = sorted(out.glob("algorithm=*/part-*.parquet"))
    metas = [results.read_metadata(p)["cell_meta"] for p in parts]
    assert len(parts) == 4
    assert len({m["ray_node_id"] for m in metas}) == 2, metas  # trials ran on both nodes
    assert {m["host"] for m in metas} == {socket.gethostname()}  # both nodes on this machine
    stacks = {tuple(m["stack_seeds"]): set() for m in metas}
    for m in metas:
        stacks[tuple(m["stack_seeds"])].add(m["ray_node_id"])
    assert sorted(stacks) == [(0, 1), (2, 3)], metas  # the cell's 4 seeds split in two stacks
    assert all(len(nodes) == 1 for nodes in stacks.values()), metas  # each stack one trial
    reference = tmp_path / "serial"
    summary = sweep.run_sweep(spec, "smoke", reference, backend="serial", progress=False)
    assert summary.ok
    pd.testing.assert_frame_equal(_table(out), _table(reference))  # a seed's rows: its seed alone
