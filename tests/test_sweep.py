"""`exo-rt sweep` on a real Ray: the local instance the command starts and stops, a two-node
cluster made on this machine (ray.cluster_utils.Cluster), Ctrl+C and --resume, bad input.

Every sweep runs as its own `exo-rt sweep` process (a clean Ray per process); a test that
fails still ends its process (SIGINT, then SIGKILL) and shuts its cluster down. The sweeps are
tiny (0.6 simulated seconds per run); the tests that start Ray are marked slow (its start-up
dominates).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import pytest

# Ray's start-up on a loaded 2-core machine took 30 s and more; a sweep process gets its time.
pytestmark = [pytest.mark.timeout(1200), pytest.mark.untimed]

TINY = """
[sweep]
base = "exo7-bench-fd"
scenario = "exo7-adaptive"
seconds = 0.6
settle_seconds = 0.2
search = "grid"
[settings]
"controller.impedance.Md.torso" = [0.5, 1.0]
"controller.adaptation.k_c" = [25.0, 50.0]
[[users]]
name = "small"
height = 1.6
mass = 58.0
[[loads]]
name = "b30"
mass = 30.0
inertia = 0.6
cog_height = 0.32
[constraints]
tracking_rms_max = {max = 5.0}
"""


def _env() -> dict[str, str]:
    return {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PYTHONUNBUFFERED": "1"}


def _sweep(args: list[str], timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "exo_rt.cli", "sweep", *args], capture_output=True,
                          text=True, timeout=timeout, env=_env())


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


@pytest.mark.slow
def test_local_sweep_table_best_and_figures(tiny, tmp_path):
    import pandas as pd

    from exo_rt.loop.config import load_config

    out = tmp_path / "out"
    r = _sweep(["--config", str(tiny), "--out", str(out), "--workers", "2"])
    assert r.returncode == 0, r.stderr[-3000:]
    assert "sweep: 4/4 trials, best interface_ratio_max" in r.stderr and "ETA" in r.stderr
    df = pd.read_parquet(out / "trials.parquet")
    csv = pd.read_csv(out / "trials.csv")
    assert len(df) == len(csv) == 4 and df["trial_id"].nunique() == 4
    for col in ("setting:controller.impedance.Md.torso", "setting:controller.adaptation.k_c", "user",
                "user_height", "load", "load_mass", "speed_scale", "seed", "interface_ratio_max",
                "interface_rms.torso", "tracking_rms_max", "actuator_peak_ratio_max", "ident_error_max",
                "effort_ratio_max", "node_id", "node_ip", "wall_seconds", "trial_score"):
        assert col in df.columns, col
    assert (df["error"].fillna("") == "").all()
    assert set(df["setting:controller.adaptation.k_c"]) == {25.0, 50.0}
    assert df["interface_ratio_max"].between(0.0, 1.0, inclusive="neither").all()
    # the robust choice is the feasible trial with the lowest worst case, written as a config
    feasible = df[df["trial_feasible"]]
    best_row = feasible.loc[feasible["trial_objective_worst"].idxmin()]
    cfg = load_config(out / "best.toml")  # what `exo-rt check` runs
    assert cfg.controller.impedance["Md"][0] == best_row["setting:controller.impedance.Md.torso"]
    assert cfg.controller.adaptation["k_c"] == best_row["setting:controller.adaptation.k_c"]
    check = subprocess.run([sys.executable, "-m", "exo_rt.cli", "check", "--config", str(out / "best.toml")],
                           capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stderr
    figs = sorted(p.name for p in (out / "figures").iterdir())
    assert figs == ["pareto.png", "setting-controller.adaptation.k_c.png",
                    "setting-controller.impedance.Md.torso.png"]
    assert all((out / "figures" / f).stat().st_size > 5000 for f in figs)
    # a second run into the same directory is refused (it would mix two sweeps)
    again = _sweep(["--config", str(tiny), "--out", str(out)])
    assert again.returncode == 2 and "--resume" in again.stderr


def test_bad_input_names_the_key_or_the_address(tiny, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.replace('"controller.adaptation.k_c"', '"controller.adaptation.gain"'))
    r = _sweep(["--config", str(bad), "--out", str(tmp_path / "o1")], timeout=120)
    assert r.returncode == 2 and "settings.controller.adaptation.gain: unknown setting" in r.stderr
    r = _sweep(["--config", str(tiny), "--out", str(tmp_path / "o2"), "--address", "127.0.0.1:9"], timeout=120)
    assert r.returncode == 2 and "--address 127.0.0.1:9: unreachable" in r.stderr
    r = _sweep(["--config", str(tiny), "--out", str(tmp_path / "o3"), "--address", "somewhere"], timeout=120)
    assert r.returncode == 2 and "expected HOST:PORT" in r.stderr
    r = _sweep(["--config", "no-such-sweep", "--out", str(tmp_path / "o4")], timeout=120)
    assert r.returncode == 2 and "no-such-sweep" in r.stderr


@pytest.fixture
def two_node_cluster() -> Iterator[object]:
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True,
                      head_node_args={"num_cpus": 1, "include_dashboard": False,
                                      "object_store_memory": 100 * 1024 * 1024})
    try:
        cluster.add_node(num_cpus=1, object_store_memory=100 * 1024 * 1024)
        cluster.wait_for_nodes()
        yield cluster
    finally:
        cluster.shutdown()


@pytest.mark.slow
def test_two_node_cluster_runs_trials_on_both(two_node_cluster, tiny, tmp_path):
    import pandas as pd

    out = tmp_path / "out"
    r = _sweep(["--config", str(tiny), "--out", str(out), "--address", two_node_cluster.address])
    assert r.returncode == 0, r.stderr[-3000:]
    assert "2 node(s), 2 CPU(s)" in r.stderr
    df = pd.read_parquet(out / "trials.parquet")
    nodes = {n.node_id for n in two_node_cluster.list_all_nodes()}
    assert len(nodes) == 2
    assert set(df["node_id"]) == nodes  # every trial ran on a node of the cluster, both were used
    # the cluster outlives the command that used it
    assert all(n.remaining_processes_alive() for n in two_node_cluster.list_all_nodes())


@pytest.mark.slow
def test_ctrl_c_keeps_finished_trials_and_resume_continues(tmp_path):
    import pandas as pd

    sweep = tmp_path / "six.toml"
    sweep.write_text(TINY.replace('[0.5, 1.0]', '[0.5, 1.0, 2.0]').replace("seconds = 0.6", "seconds = 1.0"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "exo_rt.cli", "sweep", "--config", str(sweep),
                             "--out", str(out), "--workers", "1"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env())
    jsonl = out / "trials.jsonl"
    try:
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and proc.poll() is None:
            if jsonl.is_file() and jsonl.read_text().count("\n") >= 1:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=300)
    finally:
        _stop(proc)
    first = [json.loads(x) for x in jsonl.read_text().splitlines()]
    assert proc.returncode == 130, err[-3000:]
    assert "continue with --resume" in err
    assert 1 <= len(first) < 6
    assert len(pd.read_parquet(out / "trials.parquet")["trial_id"].unique()) == len(first)
    r = _sweep(["--out", str(out), "--resume", "--workers", "1"])
    assert r.returncode == 0, r.stderr[-3000:]
    df = pd.read_parquet(out / "trials.parquet")
    assert df["trial_id"].nunique() == 6
    points = set(zip(df["setting:controller.impedance.Md.torso"], df["setting:controller.adaptation.k_c"]))
    assert len(points) == 6  # every grid point once
    kept = df.set_index("trial_id")
    for rec in first:  # the finished trials were not run again
        assert kept.loc[rec["trial_id"], "wall_seconds"] == pytest.approx(rec["rows"][0]["wall_seconds"])
