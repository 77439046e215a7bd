"""Bad daemon configs: each names its file and key; `exo-rt check` exits 2; every one through
`exo-rt run` exits 2 and sends nothing, seen by a listener in the same private namespace that is
shown to receive the good config's frames before and after (a positive control)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from exo_rt.loop.config import ConfigError, load_config

pytestmark = pytest.mark.untimed  # tests/conftest.py: beside the timed process tests

ROOT = Path(__file__).resolve().parents[1]
GOOD = (ROOT / "exo_rt" / "data" / "configs" / "exo7-bench-fd.toml").read_text()

# (name, edit of the good TOML text, text expected in the error)
BAD = [
    ("toml", lambda s: s + "\n[loop\n", "invalid TOML"),
    ("unknown_top", lambda s: "colour = 1\n" + s, "unknown key(s) ['colour']"),
    ("rate_negative", lambda s: s.replace("rate_hz = 1000", "rate_hz = -5"), "loop.rate_hz"),
    ("rate_string", lambda s: s.replace("rate_hz = 1000", 'rate_hz = "fast"'), "loop.rate_hz"),
    ("rate_vs_dbc", lambda s: s.replace("rate_hz = 1000", "rate_hz = 500"), "loop.rate_hz"),
    ("collect_fraction", lambda s: s.replace("collect_fraction = 0.6", "collect_fraction = 600.0"), "loop.collect_fraction"),
    ("gc_freeze_type", lambda s: s.replace("gc_freeze = true", "gc_freeze = 1"), "loop.gc_freeze"),
    ("model", lambda s: s.replace('robot = "exo7"', 'robot = "bleex"'), "model.robot"),
    ("map_missing_file", lambda s: s.replace("exo7_fd.map.toml", "nope.map.toml"), "can.map"),
    ("dbc_not_list", lambda s: s.replace('[can]\n', '[can]\ndbc = 3\n'), "can.dbc"),
    ("no_bus", lambda s: s.split("[[bus]]")[0] + "[lifecycle]" + s.split("[lifecycle]")[1], "bus: expected one or more"),
    ("bus_interface_missing", lambda s: s.replace('interface = "udp_multicast"\nchannel = "239.74.163.2"', 'channel = "239.74.163.2"'), "missing key 'interface'"),
    ("bus_unknown_key", lambda s: s.replace('dbc_bus = "left"', 'dbc_bus = "left"\nspeed = 3'), "unknown key(s) ['speed']"),
    ("bus_dbc_bus", lambda s: s.replace('dbc_bus = "left"', 'dbc_bus = "middle"'), "dbc_bus"),
    ("bus_dup_name", lambda s: s.replace('name = "right"', 'name = "left"'), "used more than once"),
    ("bus_bitrate", lambda s: s.replace("bitrate = 1000000\ndata_bitrate", "bitrate = 0\ndata_bitrate", 1), "bitrate"),
    ("bus_load", lambda s: s.replace("data_bitrate = 5000000", "data_bitrate = 2000000"), "bus load over budget"),
    ("heartbeat", lambda s: re.sub(r"heartbeat_timeout_cycles = \d+", "heartbeat_timeout_cycles = 0", s), "lifecycle.heartbeat_timeout_cycles"),
    ("e2e_max", lambda s: s.replace("e2e_max_errors = 10", "e2e_max_errors = -1"), "lifecycle.e2e_max_errors"),
    ("law", lambda s: s.replace('law = "ls_safeguarded"', 'law = "magic"'), "controller.law"),
    ("q0_source", lambda s: s.replace('q0_source = "imu"', 'q0_source = "camera"'), "controller.q0_source"),
    ("impedance", lambda s: s.replace("Kd = 100.0", "Kd = -100.0"), "Kd"),
    ("adaptation_key", lambda s: s.replace("k_c = 50.0", "k_c = 50.0\ngain = 3"), "controller.adaptation"),
    ("limits_fraction", lambda s: s.replace("fraction = 1.0\nrate", "fraction = 1.5\nrate"), "limits.fraction"),
    ("wall_margin", lambda s: s.replace("wall_margin_rad = 0.026", "wall_margin_rad = 0.9"), "limits"),
    ("safe_mode", lambda s: s.replace('mode = "ramp"', 'mode = "coast"'), "safe_state.mode"),
    ("ramp_cycles", lambda s: s.replace("ramp_cycles = 20", "ramp_cycles = 0"), "safe_state.ramp_cycles"),
    ("estimation", lambda s: s.replace("cutoff_hz = 40.0", "cutoff_hz = 900.0"), "estimation.cutoff_hz"),
    ("telemetry", lambda s: s.replace("enabled = false", "enabled = false\nrates = { fancy = 3 }"), "telemetry.rates.fancy"),
]


def _write(tmp_path: Path, name: str, text: str) -> Path:
    # beside the shipped configs' relative paths: ../dbc resolves from configs/
    p = tmp_path / "configs" / f"{name}.toml"
    p.parent.mkdir(exist_ok=True)
    (tmp_path / "dbc").mkdir(exist_ok=True)
    for f in (ROOT / "exo_rt" / "data" / "dbc").glob("*.*"):  # the DBCs and their signal maps
        dst = tmp_path / "dbc" / f.name
        if not dst.exists():
            dst.symlink_to(f)
    p.write_text(text)
    return p


def test_good_config_loads() -> None:
    cfg = load_config(ROOT / "exo_rt" / "data" / "configs" / "exo7-bench-fd.toml")
    assert cfg.loop.rate_hz == 1000 and len(cfg.buses) == 2 and all(b.load < 0.7 for b in cfg.bus_loads)
    for name in ("exo7-classic.toml", "exo7-virtual.toml"):
        load_config(ROOT / "exo_rt" / "data" / "configs" / name)


@pytest.mark.parametrize("name,edit,expect", BAD, ids=[b[0] for b in BAD])
def test_bad_config_names_the_key(tmp_path: Path, name: str, edit, expect: str) -> None:
    text = edit(GOOD)
    assert text != GOOD, "the edit did not change the config"
    p = _write(tmp_path, name, text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert expect in str(e.value) and str(p) in str(e.value)


def test_check_cli_exit_codes(tmp_path: Path) -> None:
    ok = subprocess.run([sys.executable, "-m", "exo_rt.cli", "check", "--config",
                         str(ROOT / "exo_rt" / "data" / "configs" / "exo7-bench-fd.toml")], capture_output=True, text=True)
    assert ok.returncode == 0 and "bus left: load" in ok.stdout
    bad = _write(tmp_path, "bad", GOOD.replace('law = "ls_safeguarded"', 'law = "magic"'))
    r = subprocess.run([sys.executable, "-m", "exo_rt.cli", "check", "--config", str(bad)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "controller.law" in r.stderr


# Records every frame it receives on both bench buses, with its CLOCK_MONOTONIC receive time (the
# same clock in every process of the machine), so the test can tell whose window a frame fell in.
LISTENER = """
import sys, time
from exo_rt.can.bus import BusConfig, open_bus
ports = [open_bus(BusConfig(name=n, interface="udp_multicast", channel=c, fd=True, options={"port": p}))
         for n, c, p in (("l", "239.74.163.2", 43113), ("r", "239.74.163.3", 43114))]
out = open(sys.argv[1], "w")
print("READY", flush=True)
while True:
    for port in ports:
        for msg in port.drain():
            out.write(f"{time.monotonic():.6f} {msg.arbitration_id}\\n")
    out.flush()
    time.sleep(0.005)
"""

# Each config in its own process running `exo-rt run`'s entry point (exo_rt.cli.main), forked from
# one interpreter that has imported what `run` imports: a fresh interpreter per config cost ~1-3 s
# of imports each, 29 times. A config that is (wrongly) accepted would run for ever: bounded,
# killed, reported as RAN.
RUNNER = """
import json, os, select, signal, sys, time
import exo_rt.cli, exo_rt.loop.cli_run, exo_rt.loop.daemon, exo_rt.can.bus  # what `run` imports
def run(c):
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        os.dup2(w, 2)
        try:
            code = exo_rt.cli.main(["run", "--config", c])
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
        except BaseException:
            import traceback; traceback.print_exc(); code = 1
        sys.stderr.flush()
        os._exit(code)
    os.close(w)
    err, deadline = b"", time.monotonic() + 120
    while time.monotonic() < deadline:
        if select.select([r], [], [], 0.5)[0]:
            chunk = os.read(r, 65536)
            if not chunk:
                break
            err += chunk
    else:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        return {"config": c, "code": "RAN", "stderr": err.decode()[-2000:]}
    _, status = os.waitpid(pid, 0)
    return {"config": c, "code": os.waitstatus_to_exitcode(status), "stderr": err.decode()[-2000:]}
print(json.dumps([run(c) for c in sys.argv[1:]]), flush=True)
"""
SYNC_ID = 0x001  # the daemon's SYNC, sent every cycle from the first (exo7_fd.dbc)


def _frames(path: Path) -> list[tuple[float, int]]:
    lines = path.read_text().splitlines() if path.exists() else []
    return [(float(t), int(i)) for t, i in (ln.split() for ln in lines if ln.count(" ") == 1)]


def _good_run(netns_session, cfg: Path, rx_file: Path) -> tuple[float, float, list[int]]:
    """Positive control: the good config through `exo-rt run` for 300 cycles; the ids the listener
    received while it ran. Returns (start, end, ids)."""
    t0 = time.monotonic()
    h = netns_session.spawn([sys.executable, "-m", "exo_rt.cli", "run", "--config", str(cfg),
                             "--max-cycles", "300"], name="good")
    assert h.wait(timeout=120) == 0, h.errors()[-3000:]
    t1 = time.monotonic()
    deadline = t1 + 10.0
    while not any(t > t1 - 0.05 for t, _ in _frames(rx_file)) and time.monotonic() < deadline:
        time.sleep(0.05)  # the run's last frames are in the listener's file
    return t0, t1, [i for t, i in _frames(rx_file) if t0 <= t <= t1 + 0.5]


@pytest.mark.netns
@pytest.mark.timeout(600)
def test_bad_configs_send_nothing(tmp_path: Path, netns_session) -> None:
    """Every malformed config through `exo-rt run`: exit 2, the error names the file and the key,
    and an independent listener on both buses receives no frame while they run; the same listener
    receives the good config's SYNCs before and after them (it can see what it must not see)."""
    (tmp_path / "listen.py").write_text(LISTENER)
    (tmp_path / "runner.py").write_text(RUNNER)
    rx_file = tmp_path / "frames.txt"
    good = _write(tmp_path, "good", GOOD)
    cfgs = {str(_write(tmp_path, name, edit(GOOD))): (name, expect) for name, edit, expect in BAD}
    rx = netns_session.spawn([sys.executable, str(tmp_path / "listen.py"), str(rx_file)], name="listener")
    rx.wait_for_output("READY", timeout=30)

    a0, a1, before = _good_run(netns_session, good, rx_file)
    assert before.count(SYNC_ID) >= 100, f"listener heard {len(before)} frames of the good run"
    time.sleep(0.3)  # past the good run's last frame
    b0 = time.monotonic()
    runs = netns_session.spawn([sys.executable, str(tmp_path / "runner.py"), *cfgs], name="bad-runs")
    assert runs.wait(timeout=600) == 0, runs.errors()[-3000:]
    b1 = time.monotonic()
    results = json.loads(runs.output())
    assert len(results) == len(BAD) == 29
    for r in results:
        name, expect = cfgs[r["config"]]
        assert r["code"] == 2, (name, r)
        assert expect in r["stderr"] and r["config"] in r["stderr"], (name, r["stderr"])
    time.sleep(0.3)
    c0, c1, after = _good_run(netns_session, good, rx_file)
    assert after.count(SYNC_ID) >= 100, f"listener heard {len(after)} frames of the second good run"
    assert rx.poll() is None, rx.errors()  # one listener throughout
    during = [(t, i) for t, i in _frames(rx_file) if a1 + 0.3 <= t < c0]
    assert during == [], f"{len(during)} frames while the bad configs ran ({b0:.3f}..{b1:.3f}): {during[:5]}"
