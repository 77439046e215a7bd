"""deploy/exo-rt.service against the daemon's own figures (issue 14 item 2).

The unit's watchdog, restart and stop settings only make sense together with what the daemon
does: how often it feeds the watchdog at each shipped config's rate, how long its safe stop takes,
which exit codes mean what, and how fast the drives' own watchdogs stop the actuators (the first
line of safety; the service watchdog is about recovery). Read from the unit file and the shipped
configs, computed with the daemon's own functions.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from exo_rt.loop.config import load_config
from exo_rt.loop.daemon import STOP_DISABLED_CYCLES
from exo_rt.loop.systemd import watchdog_cycles
from exo_rt.resources import data_dir

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "deploy" / "exo-rt.service"
CONFIGS = data_dir() / "configs"
DAEMON_CONFIGS = sorted(p for p in CONFIGS.glob("exo7-*.toml"))
PLANT_CONFIGS = sorted(CONFIGS.glob("plant-*.toml"))
# A real drive's command watchdog is tens of milliseconds (issue 14 item 1): the shipped
# emulator configs model that.
DRIVE_WATCHDOG_MAX_MS = 50.0


def _unit() -> dict[str, dict[str, str]]:
    """Section -> key -> last assignment (systemd: the last one wins)."""
    out: dict[str, dict[str, str]] = {}
    sec: dict[str, str] = {}
    for raw in UNIT.read_text().splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("["):
            sec = out.setdefault(line.strip("[]"), {})
            continue
        k, _, v = line.partition("=")
        sec[k.strip()] = v.strip()
    return out


def _seconds(value: str) -> float:
    """A systemd time span ("2", "500ms", "1min 30s") in seconds."""
    units = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "sec": 1.0, "min": 60.0, "m": 60.0, "h": 3600.0}
    total = 0.0
    parts = re.findall(r"([0-9.]+)\s*([a-z]*)", value)
    assert parts, value
    for num, unit in parts:
        total += float(num) * units[unit or "s"]
    return total


SERVICE = _unit()["Service"]
UNIT_SEC = _unit()["Unit"]


def test_shipped_configs_are_found() -> None:
    assert {p.name for p in DAEMON_CONFIGS} >= {"exo7-bench-fd.toml", "exo7-classic.toml"}
    assert PLANT_CONFIGS


@pytest.mark.parametrize("path", DAEMON_CONFIGS, ids=lambda p: p.stem)
def test_the_loop_feeds_the_watchdog_twice_per_interval(path: Path) -> None:
    """sd_watchdog_enabled(3): ping at half the interval. The loop pings every
    ``watchdog_cycles(WatchdogSec, rate)`` cycle numbers, which count periods of the wall clock
    (tests/test_watchdog_daemon.py checks that skipped numbers do not skip the ping)."""
    wd = _seconds(SERVICE["WatchdogSec"])
    rate = load_config(path).loop.rate_hz
    every = watchdog_cycles(wd, rate)
    assert 1 <= every and every / rate <= wd / 2 + 1e-12, (path.name, every, rate, wd)


@pytest.mark.parametrize("path", DAEMON_CONFIGS, ids=lambda p: p.stem)
def test_stop_timeout_outlasts_the_safe_stop(path: Path) -> None:
    """SIGTERM (KillSignal): the daemon ramps to zero, disables, sends STOP_DISABLED_CYCLES more
    disabled commands and exits 0; TimeoutStopSec must leave it that time many times over, or
    systemd SIGKILLs it mid-ramp and the drives' watchdogs are what stops them."""
    cfg = load_config(path)
    s = cfg.safe_state
    cycles = (s.ramp_cycles if s.mode == "ramp" else s.damping_cycles) + STOP_DISABLED_CYCLES
    safe_stop_s = cycles / cfg.loop.rate_hz
    assert SERVICE["KillSignal"] == "SIGTERM"
    assert _seconds(SERVICE["TimeoutStopSec"]) >= 10 * safe_stop_s, (path.name, safe_stop_s)


@pytest.mark.parametrize("path", PLANT_CONFIGS, ids=lambda p: p.stem)
def test_drive_watchdogs_stop_the_actuators_long_before_the_service_watchdog(path: Path) -> None:
    drives = tomllib.loads(path.read_text()).get("drives", {})
    ms = float(drives["watchdog_ms"])
    assert 0 < ms <= DRIVE_WATCHDOG_MAX_MS, (path.name, ms)
    assert ms / 1e3 < _seconds(SERVICE["WatchdogSec"]) / 10


def test_restart_policy_matches_the_exit_codes() -> None:
    """on-failure restarts after a non-zero exit, a signal, a timeout or the watchdog
    (systemd.service(5)), not after the clean stop (exit 0). ``exo-rt run`` exits 2 for a bad
    config, which no restart can fix: RestartPreventExitStatus keeps it from a crash loop."""
    assert SERVICE["Restart"] == "on-failure"
    assert SERVICE["RestartPreventExitStatus"].split() == ["2"]
    from exo_rt.loop import cli_run

    doc = cli_run.__doc__ or ""
    assert "0 after a clean stop" in doc and "2 for a bad config" in doc and "1 for an unexpected error" in doc


def test_a_crash_loop_reaches_the_start_limit() -> None:
    """StartLimitBurst starts within StartLimitIntervalSec stop the retries; with RestartSec
    between starts, a daemon that dies at once must be able to reach the burst in the interval."""
    burst = int(UNIT_SEC["StartLimitBurst"])
    interval = _seconds(UNIT_SEC["StartLimitIntervalSec"])
    assert burst >= 2 and burst * _seconds(SERVICE["RestartSec"]) < interval


def test_a_spinning_loop_is_signalled_before_the_watchdog_fires() -> None:
    """LimitRTTIME soft:hard: SIGXCPU, then SIGKILL, for a SCHED_FIFO loop that never blocks;
    both before WatchdogSec, so a runaway real-time thread cannot hold the cores that long."""
    soft, hard = (_seconds(x) for x in SERVICE["LimitRTTIME"].split(":"))
    assert 0 < soft < hard < _seconds(SERVICE["WatchdogSec"])


def test_the_unit_parser_reads_systemd_time_spans() -> None:
    assert _seconds("2") == 2.0 and _seconds("500ms") == 0.5 and _seconds("1min 30s") == 90.0
