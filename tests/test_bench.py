"""exo-rt bench: argument errors, its helpers, a short real run and Ctrl+C in the middle.

The real runs start the emulator, a CAN tap, the daemon, the telemetry monitor and the panel
inside a private network namespace (this kernel has no vcan), so they are marked netns/slow. The
short run must be a `success` (complete, within 10 % of the offline run, 0 frames lost, complete
CAN log), with the recordings, and leave no process and no namespace behind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from exo_rt.bench import report as rp
from exo_rt.bench.transport import vcan_fd_ready

ROOT = Path(__file__).resolve().parents[1]
EXO_RT = [sys.executable, "-m", "exo_rt.cli"]


def _bench(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*EXO_RT, "bench", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


# ---- arguments ----------------------------------------------------------------------------------

@pytest.mark.parametrize("args, needle", [
    (["--seconds", "-3"], "--seconds: must be finite and >= 2"),
    (["--seconds", "abc"], "--seconds: 'abc' is not a number"),
    (["--seconds", "nan"], "--seconds: must be finite"),
    (["--state-hz", "300"], "--state-hz: must divide the 1000 Hz control rate"),
    (["--rate-hz", "200", "--state-hz", "250"], "--state-hz 250: exceeds the control rate 200 Hz"),
    (["--scenario", "nope"], "--scenario: unknown scenario 'nope'"),
    (["--scenario", "exo7-known"], "does not run the daemon's law 'ls_safeguarded'"),
    (["--transport", "tcp"], "invalid choice: 'tcp'"),
])
def test_bad_arguments_are_named(tmp_path: Path, args: list[str], needle: str) -> None:
    res = _bench("--out", str(tmp_path / "o"), *args)
    assert res.returncode == 2, res
    assert needle in res.stderr, res.stderr


@pytest.mark.parametrize("rate, state", [(None, 250), (1000.0, 250), (200.0, 200), (100.0, 100)])
def test_state_rate_defaults_to_250_hz_or_the_loop_rate_below(tmp_path: Path, rate: float | None,
                                                             state: int) -> None:
    import argparse

    from exo_rt.bench.cli import _check, configure

    p = argparse.ArgumentParser()
    configure(p)
    args = p.parse_args(["--out", str(tmp_path / "o")] + ([] if rate is None else ["--rate-hz", str(rate)]))
    assert args.state_hz is None
    assert _check(args) is None
    assert args.state_hz == state


def test_the_default_is_free_running_at_the_measured_rate(tmp_path: Path) -> None:
    import argparse

    from exo_rt.bench.cli import FREE_RATE_HZ, _check, configure

    p = argparse.ArgumentParser()
    configure(p)
    args = p.parse_args(["--out", str(tmp_path / "o")])
    assert _check(args) is None and args.mode == "free" and args.rate_hz == FREE_RATE_HZ
    args = p.parse_args(["--out", str(tmp_path / "o"), "--lockstep"])  # lockstep: the config's rate
    assert _check(args) is None and args.mode == "lockstep" and args.rate_hz is None
    args = p.parse_args(["--out", str(tmp_path / "o"), "--rate-hz", "500"])
    assert _check(args) is None and args.mode == "free" and args.rate_hz == 500.0


def test_out_must_be_a_folder_and_out_is_required(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    res = _bench("--out", str(f))
    assert res.returncode == 2 and "exists and is not a folder" in res.stderr
    res = _bench("--seconds", "5")
    assert res.returncode == 2 and "--out" in res.stderr


@pytest.mark.skipif(vcan_fd_ready()[0], reason="this machine has vcan0/vcan1")
def test_forced_vcan_without_vcan_is_refused(tmp_path: Path) -> None:
    res = _bench("--out", str(tmp_path / "o"), "--transport", "vcan")
    assert res.returncode == 2 and "--transport vcan: no vcan0" in res.stderr, res.stderr


# ---- helpers ----------------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["free", "lockstep"])
def test_derived_configs_keep_every_shipped_setting(tmp_path: Path, mode: str) -> None:
    """The bench's daemon.toml and plant.toml (written with tomli-w) read back as the shipped
    configs with only the keys the bench decides replaced (the mode sets the emulator's clock and,
    in lockstep, the daemon's collection window), and `exo-rt check` accepts the daemon's."""
    from exo_rt.bench.configs import COLLECT_FRACTION, DAEMON_BASE, PLANT_BASE, write_run_configs
    from exo_rt.bench.transport import netns_transport

    rc = write_run_configs(tmp_path, netns_transport(), seed=7, state_hz=100, mode=mode)
    shipped_d, shipped_p = (tomllib.loads(p.read_text()) for p in (DAEMON_BASE, PLANT_BASE))
    d, p = (tomllib.loads(f.read_text()) for f in (rc.daemon, rc.plant))
    for key in ("controller", "estimation", "limits", "safe_state", "lifecycle", "model", "rt"):
        assert d[key] == shipped_d[key], key
    window = {}
    if mode == "lockstep":  # the co-simulation's window, one physics period per control step
        window = {"collect_fraction": COLLECT_FRACTION,
                  "feedback": {**shipped_d["loop"].get("feedback", {}), "elapsed": "steps"}}
    assert d["loop"] == {**shipped_d["loop"], **window}
    assert (d["loop"].get("collect_fraction") == COLLECT_FRACTION) == (mode == "lockstep")
    can_files = [d["can"]["map"]] if "map" in d["can"] else d["can"]["dbc"]  # the map names its DBCs
    assert can_files and all(Path(f).is_absolute() and Path(f).is_file() for f in can_files)
    assert d["telemetry"]["enabled"] is True and [b["name"] for b in d["bus"]] == ["left", "right"]
    assert p["emulator"]["seed"] == 7 and p["emulator"]["clock"] == mode and rc.mode == mode
    shipped_emu = {k: v for k, v in shipped_p["emulator"].items() if k not in ("seed", "clock", "free_run_after_periods")}
    assert {k: p["emulator"][k] for k in shipped_emu} == shipped_emu
    assert p["scenario"] == shipped_p["scenario"]
    res = subprocess.run([*EXO_RT, "check", "--config", str(rc.daemon)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_a_rate_below_the_shipped_one_derives_the_bus_description(tmp_path: Path) -> None:
    """--rate-hz 250: the per-period messages (SYNC, commands, feedback) get a 4 ms cycle in a
    derived signal map that both the daemon and the emulator read; slower messages keep theirs;
    `exo-rt check` accepts the daemon's config (its SYNC cycle matches the loop rate)."""
    from exo_rt.bench.configs import write_run_configs
    from exo_rt.bench.transport import netns_transport

    rc = write_run_configs(tmp_path, netns_transport(), seed=0, state_hz=250, rate_hz=250.0)
    d, p = (tomllib.loads(f.read_text()) for f in (rc.daemon, rc.plant))
    derived = tomllib.loads((tmp_path / "bus.map.toml").read_text())
    assert d["can"]["map"] == p["emulator"]["signal_map"] == str(tmp_path / "bus.map.toml")
    assert d["loop"]["rate_hz"] == 250.0 and p["emulator"]["dt_ms"] == 4.0 and rc.rate_hz == 250.0
    cycles = {name: m.get("cycle_ms") for name, m in derived["messages"].items()}
    assert cycles["SYNC"] == 4.0 and cycles["DriveCmd_torso"] == 4.0
    assert cycles.get("DriveDiag_torso") != 4.0  # a 10 ms message keeps its own cycle
    res = subprocess.run([*EXO_RT, "check", "--config", str(rc.daemon)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    same = write_run_configs(tmp_path / "same", netns_transport(), seed=0, state_hz=250, rate_hz=1000.0)
    assert not (tmp_path / "same" / "bus.map.toml").exists() and same.rate_hz == 1000.0


def test_the_replay_of_a_run_below_1_khz_takes_its_rate(tmp_path: Path) -> None:
    """The bench's replay (exo_rt.loop.replay.offline_config) of a 500 Hz run: the telemetry
    publisher its daemon opens takes the config (off, rates within the control rate); the 1 kHz
    defaults it used to take are refused at that rate (the positive control)."""
    from exo_rt.bench.configs import write_run_configs
    from exo_rt.bench.transport import netns_transport
    from exo_rt.loop.config import load_config
    from exo_rt.loop.replay import offline_config
    from exo_rt.telemetry.config import TelemetryConfig, TelemetryConfigError
    from exo_rt.telemetry.publisher import TelemetryPublisher
    from exo_rt.telemetry.schema import Layout

    rc = write_run_configs(tmp_path, netns_transport(), seed=0, state_hz=250, mode="free", rate_hz=500.0)
    cfg = offline_config(load_config(rc.daemon), "rate")
    assert cfg.loop.rate_hz == 500.0 and not cfg.telemetry.enabled
    assert cfg.telemetry.rates["state"] == 500.0 and cfg.telemetry.rates["health"] == 2.0
    lay = Layout(7, 7, n_params=4, n_combos=4, n_buses=2)
    TelemetryPublisher(cfg.telemetry, cfg.device_id, lay, cfg.loop.rate_hz).close()  # as Daemon.open
    with pytest.raises(TelemetryConfigError, match="exceeds the control rate"):
        TelemetryPublisher(TelemetryConfig(enabled=False), cfg.device_id, lay, cfg.loop.rate_hz)


def test_vcan_detection_reads_the_links(tmp_path: Path) -> None:
    assert vcan_fd_ready(tmp_path)[1].startswith("no vcan0")
    for ch, mtu in (("vcan0", 72), ("vcan1", 16)):
        (tmp_path / ch).mkdir()
        (tmp_path / ch / "mtu").write_text(f"{mtu}\n")
        (tmp_path / ch / "flags").write_text("0x1\n")
    ok, why = vcan_fd_ready(tmp_path)
    assert not ok and "vcan1: mtu 16 carries no CAN FD" in why


def test_cycle_unwrap_and_running_window() -> None:
    sync = np.array([-1, -1, 65534, 65535, 0, 1, 1, 2])
    assert rp.unwrap_cycles(sync).tolist() == [-1, -1, 65534, 65535, 65536, 65537, 65537, 65538]
    tr = [[0, "configuring", "waiting", ""], [10, "waiting", "ready", ""], [20, "ready", "running", ""],
          [90, "running", "safe_stop", "fault"], [95, "safe_stop", "fault", ""], [120, "ready", "running", ""]]
    assert rp.running_window(tr) == (120, None)
    assert rp.running_window(tr[:5]) == (20, 90)
    assert rp.running_window(tr[:2]) is None


def test_realtime_criteria_both_sides_and_the_busy_bound_scales_with_the_period() -> None:
    """Item 4's criteria: each fails just past its bound and holds just inside; the busy CPU
    bounds are 15 % / 40 % of the period (150 / 400 us at 1 kHz, 600 / 1600 us at 250 Hz)."""
    # the baseline: 10 of 1000 periods late past the daemon's slack (the period less 600 us)
    base = {"periods": 1000, "period_late_top_us": [3900.0] * 10 + [399.0] * 5}

    def timing(rate: float, **kw: float) -> dict:
        t = rp.realtime_timing({"realtime": {"running": {"executed": 990, "deadlines": 1000, "overruns": 10},
                                             "feedback": {"cycles": 990, "incomplete": 5},
                                             "cpu": {"p50_us": 100.0, "p99_us": 300.0},
                                             "active": {"p50_us": 600.0}}},
                               None, base, "free", 0.995, rate)
        t.update(kw)
        return t
    assert rp.realtime_problems(timing(1000.0)) == []
    t = timing(1000.0)
    assert (t["baseline_late_threshold_us"], t["baseline_late_ratio"], t["overrun_vs_baseline"]) == (400.0, 0.01, 1.01)
    assert (timing(1000.0)["busy_limit_p50_us"], timing(250.0)["busy_limit_p99_us"]) == (150.0, 1600.0)
    for key, bad, good in (("plant_wall_ratio", 0.98, 0.99), ("executed_ratio", 0.96, 0.97),
                           ("incomplete_feedback_ratio", 0.011, 0.01), ("overrun_vs_baseline", 3.1, 3.0),
                           ("busy_p50_us", 151.0, 150.0), ("busy_p99_us", 401.0, 400.0)):
        assert [p.split(" = ")[0] for p in rp.realtime_problems(timing(1000.0, **{key: bad}))] == [
            f"real time: timing.{key}"], key
        assert rp.realtime_problems(timing(1000.0, **{key: good})) == [], key
    assert rp.realtime_problems(timing(250.0, busy_p50_us=600.0, busy_p99_us=1600.0)) == []
    assert len(rp.realtime_problems(timing(250.0, busy_p50_us=601.0))) == 1
    assert rp.realtime_problems(timing(1000.0, busy_p99_us=None)) == ["real time: timing.busy_p99_us unknown"]


def test_baseline_counts_a_stall_in_every_period_it_covers_and_against_the_daemons_slack() -> None:
    """The probe baseline: each period's latest wake-up; the late ratio past a threshold, both
    sides of it; 'late by more than a period' (the old reading) beside it."""
    from exo_rt.bench.baseline import late_ratio_over, per_period_late, summary

    late = np.full(80, 20_000)  # 10 periods of 8 probes, 20 us late each
    late[17] = 3_500_000  # a 3.5 ms stall in period 2
    late[40:49] = np.arange(9_000_000, 0, -1_000_000)  # a 9 ms one from period 5 into period 6
    assert per_period_late(late, 8).tolist() == [20_000, 20_000, 3_500_000, 20_000, 20_000,
                                                 9_000_000, 1_000_000, 20_000, 20_000, 20_000]
    doc = summary(late, 4_000_000, 500_000)
    assert (doc["periods"], doc["probes"], doc["late_max_us"]) == (10, 80, 9000.0)
    assert doc["period_late_top_us"][:3] == [9000.0, 3500.0, 1000.0]
    assert doc["late_over_period_ratio"] == 0.1  # only the 9 ms stall passes a whole period
    assert late_ratio_over(doc, 3499.0) == 0.2 and late_ratio_over(doc, 3500.0) == 0.1
    assert late_ratio_over(doc, 999.0) == 0.3 and late_ratio_over(doc, 9000.0) == 0.0
    assert rp.baseline_late_ratio(doc, 600.0, 250.0) == (0.2, 3400.0)
    assert rp.baseline_late_ratio(None, 600.0, 250.0) == (None, None)
    assert rp.baseline_late_ratio(doc, None, 250.0) == (None, None)


def test_baseline_process_probes_a_quarter_period_and_refuses_a_bad_probe(tmp_path: Path) -> None:
    """The real sleep loop (SCHED_OTHER here): about four probes a period over the time it ran,
    every period's lateness kept; a probe longer than the period is refused by name."""
    cmd = [sys.executable, "-m", "exo_rt.bench.baseline", "--period-us", "4000"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "READY"
        time.sleep(1.0)
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    doc = json.loads(next(line for line in out.splitlines() if line.startswith("DONE "))[5:])
    assert doc["probe_us"] == 1000.0 and doc["period_us"] == 4000.0
    assert 150 <= doc["periods"] <= 400 and 4 * doc["periods"] <= doc["probes"] < 4 * doc["periods"] + 4
    assert 1 <= len(doc["period_late_top_us"]) <= 64 and doc["late_max_us"] >= doc["late_p99_us"] >= 0
    bad = subprocess.run([*cmd, "--probe-us", "5000"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--probe-us must be in [50, --period-us 4000], got 5000" in bad.stderr


def test_compare_flags_a_link_outside_the_tolerance() -> None:
    off = {"interface_moment_rms": [1.0, 2.0], "tracking_rms_deg": [0.1, 0.2]}
    ok = rp.compare({"interface_moment_rms": [1.05, 1.9], "tracking_rms_deg": [0.1, 0.21]}, off)
    bad = rp.compare({"interface_moment_rms": [1.05, 2.5], "tracking_rms_deg": [0.1, 0.21]}, off)
    assert ok["within_tolerance"] and not bad["within_tolerance"]
    assert bad["interface_moment_rms_max_rel_diff"] == 0.25


# ---- real runs ----------------------------------------------------------------------------------

def _leftovers(out: Path, rep: dict) -> list[str]:
    """Processes whose command line names the run's folder, the supervisor, and any process still
    in the run's network namespace."""
    found = []
    ino = rep["transport"].get("netns_inode")
    sup = rep["transport"].get("supervisor_pid")
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            if str(out) in cmd:
                found.append(f"{d.name}: {cmd}")
            if ino is not None and os.stat(d / "ns" / "net").st_ino == ino:
                found.append(f"{d.name} in the bench namespace: {cmd}")
        except OSError:
            continue
        if sup is not None and int(d.name) == sup:
            found.append(f"supervisor {sup} alive")
    return found


@pytest.mark.netns
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_short_bench_run_writes_the_report_and_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "bench"
    res = _bench("--seconds", "6", "--lockstep", "--out", str(out), timeout=280)
    rep = json.loads((out / "report.json").read_text())
    # the bench's own verdict: complete, within 10 % of the offline run, nothing lost
    assert rep["success"] is True and rep["success_problems"] == [], (rep["success_problems"], rep.get("failures"))
    assert res.returncode == 0, res.stderr[-3000:]
    assert rep["phase_reached"] == "done" and rep["complete"] is True and rep["faults"] == []
    assert rep["comparison"]["within_tolerance"] is True
    assert rep["comparison"]["interface_moment_rms_max_rel_diff"] <= rep["comparison"]["tolerance"]
    assert rep["comparison"]["tracking_rms_deg_max_rel_diff"] <= rep["comparison"]["tolerance"]
    assert rep["transport"]["kind"] in ("exo_mcast", "udp_multicast") and rep["transport"]["netns_inode"]
    assert rep["seconds"]["requested"] == 6.0
    for key in ("rate_hz", "period_jitter_p99_us", "compute_p50_us", "compute_p99_us", "overrun_ratio"):
        assert key in rep["timing"]
    assert rep["timing"]["rate_hz"] and rep["timing"]["rate_hz"] > 0
    bus = rep["bus"]
    for key in ("load", "frames_sent", "frames_received", "frames_lost", "e2e_errors"):
        assert key in bus
    assert set(bus["per_bus"]) == {"left", "right"} and bus["frames_sent"] > 1000
    # lost = sent and never received, at either end; late feedback is reported apart
    parts = (bus["commands_lost"], bus["feedback_lost_at_daemon"], bus["syncs_lost"])
    assert None not in parts and bus["frames_lost"] == sum(parts) == 0
    assert bus["tap_frames_lost"] is not None and rep["timing"]["cycles_feedback_incomplete"] is not None
    files = rep["files"]
    assert Path(files["truth"]).is_file() and Path(files["telemetry"]).is_file()
    assert len(files["can_logs"]) == 2 and all(Path(p).stat().st_size > 0 for p in files["can_logs"])
    assert rep["exit_codes"]["daemon"] == 0, rep["failures"]  # SIGTERM: ramp, disable, clean exit
    assert rep["metrics"]["law"] == rep["offline"]["law"] == "ls_safeguarded"
    assert len(rep["metrics"]["interface_moment_rms"]) == len(rep["offline"]["interface_moment_rms"]) == 7
    assert files["figures"]
    assert "  t " in res.stdout  # one progress line a second
    assert _leftovers(out, rep) == []


@pytest.mark.netns
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sigint_in_the_middle_stops_everything_and_writes_a_partial_report(tmp_path: Path) -> None:
    out = tmp_path / "bench"
    err_path = tmp_path / "bench.err"
    with err_path.open("w") as err:
        proc = subprocess.Popen([*EXO_RT, "bench", "--seconds", "60", "--out", str(out), "--no-offline"],
                                stdout=subprocess.PIPE, stderr=err, text=True, cwd=ROOT,
                                start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while "daemon running its loop" not in err_path.read_text():
            assert proc.poll() is None, err_path.read_text()[-3000:]
            assert time.monotonic() < deadline, err_path.read_text()[-3000:]
            time.sleep(0.1)
        time.sleep(3.0)  # into arming or walking
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl+C does
        stdout, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err_path.read_text()[-3000:]
    rep = json.loads((out / "report.json").read_text())
    assert rep["stopped_by"] and rep["stopped_by"].startswith("SIGINT") and not rep["complete"]
    assert rep["exit_codes"]["daemon"] == 0 and rep["exit_codes"]["plant"] == 0
    assert Path(rep["files"]["truth"]).is_file() and Path(rep["files"]["telemetry"]).is_file()
    assert len(rep["files"]["can_logs"]) == 2
    assert _leftovers(out, rep) == []
