"""The bus is a description: the shipped configs check and compute their bus load from their
signal map, and every broken description of tests/broken_descriptions.py is refused by
``exo-rt check`` and ``exo-rt run`` (exit 2, an error naming the file and key), with nothing on
the bus: an independent listener in the same private namespace first sees the frames of the good
description (positive control), then none from the broken ones."""

from __future__ import annotations

import contextlib
import io
import json
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import broken_descriptions as bd  # noqa: E402

from exo_rt.cli import main  # noqa: E402

SHIPPED = ("exo7-bench-fd", "exo7-classic", "exo7-virtual")


def _cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(argv))
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_configs_check_and_busload_agree(name: str) -> None:
    code, out, err = _cli("check", "--config", name, "--json")
    assert code == 0, err
    summary = json.loads(out)
    loads = {b["name"]: b["load"] for b in summary["buses"]}
    assert set(loads) == {"left", "right"} and all(0.3 < v < 0.7 for v in loads.values()), loads
    prot = summary["protections"]
    assert {r["dir"] for r in prot} == {"rx", "tx"}
    assert all(r["e2e"] == "crc8_counter" for r in prot)  # the reference bus protects every frame it uses
    code, out, err = _cli("busload", "--config", name, "--json")
    assert code == 0, err
    bl = {b["name"]: round(b["load"], 4) for b in json.loads(out)["buses"]}
    assert bl == loads and all(b["frames"] for b in json.loads(out)["buses"])


def test_busload_still_reads_its_own_budget_files() -> None:
    code, out, err = _cli("busload", "--config", "busload-example", "--json")
    assert code == 0, err
    assert json.loads(out)["buses"]


@pytest.mark.parametrize("case", bd.CASES, ids=[c.name for c in bd.CASES])
def test_check_refuses_a_broken_description(case: bd.Case, tmp_path: Path) -> None:
    cfg = bd.write_case(case, tmp_path)
    code, out, err = _cli("check", "--config", str(cfg))
    assert code == 2, out + err
    assert case.expect in err, err
    assert str(bd.named_file(case, tmp_path)) in err, err  # the error names the file ...
    assert err.startswith("error: ") and out == ""


def test_at_least_fifteen_broken_descriptions() -> None:
    assert len(bd.CASES) >= 15 and len({c.name for c in bd.CASES}) == len(bd.CASES)
    assert {c.file for c in bd.CASES} == {"config", "map", "dbc"}


LISTENER = """
import os, sys, time
from exo_rt.can.bus import BusConfig, open_bus
ports = [open_bus(BusConfig(name=n, interface="udp_multicast", channel=c, fd=True, options={"port": p}))
         for n, c, p in (("l", "239.74.163.2", 43113), ("r", "239.74.163.3", 43114))]
print("READY", flush=True)
phase, seen, end = sys.argv[1], 0, time.monotonic() + 600
while time.monotonic() < end:
    for port in ports:
        seen += len(port.drain())
    if os.path.exists(phase):  # the runner says the phase is over: report it, start the next
        print("SEEN", seen, flush=True)
        os.remove(phase)
        seen = 0
    time.sleep(0.005)
"""

RUNNER = """
import subprocess, sys
def code(c, *extra):
    # a config that is (wrongly) accepted would run for ever: bound it, never leak it
    try:
        return subprocess.run([sys.executable, '-m', 'exo_rt.cli', 'run', '--config', c, *extra],
                              capture_output=True, timeout=120).returncode
    except subprocess.TimeoutExpired:
        return 'RAN'
if sys.argv[1] == 'good':
    print('CODES', code(sys.argv[2], '--max-cycles', '300'), flush=True)
else:
    print('CODES', *[code(c) for c in sys.argv[2:]], flush=True)
"""


def _phase(ns, rx, tmp: Path, *argv: str) -> tuple[list[str], int]:
    """Run the runner with ``argv``; then end the listener's phase: (exit codes, frames seen)."""
    h = ns.spawn([sys.executable, str(tmp / "runner.py"), *argv], name=f"run-{argv[0]}")
    assert h.wait(timeout=900) == 0, h.errors()
    codes = h.output().split("CODES")[1].split()
    before = rx.output().count("SEEN")
    (tmp / "phase").touch()
    deadline = time.monotonic() + 30
    while rx.output().count("SEEN") == before:
        assert time.monotonic() < deadline, rx.errors()
        time.sleep(0.05)
    seen = int(rx.output().split("SEEN")[-1].split()[0])
    return codes, seen


@pytest.mark.netns
@pytest.mark.slow
def test_run_refuses_broken_descriptions_and_sends_nothing(tmp_path: Path, netns_session) -> None:
    (tmp_path / "listen.py").write_text(LISTENER)
    (tmp_path / "runner.py").write_text(RUNNER)
    good = bd.write_case(bd.Case("good", "config", lambda s: s.replace("[rt]\n", "[rt]\n# good\n"), "", "config"),
                         tmp_path / "good")
    bad = [bd.write_case(c, tmp_path / c.name) for c in bd.CASES]
    rx = netns_session.spawn([sys.executable, str(tmp_path / "listen.py"), str(tmp_path / "phase")],
                             name="listener")
    rx.wait_for_output("READY", timeout=60)
    # positive control: the good description puts frames on the bus this listener hears (a daemon
    # waiting for its nodes sends SYNC, disabled commands and its state frame)
    codes, seen = _phase(netns_session, rx, tmp_path, "good", str(good))
    assert codes == ["0"] and seen > 300, (codes, seen)
    codes, seen = _phase(netns_session, rx, tmp_path, "bad", *map(str, bad))
    assert codes == ["2"] * len(bad), list(zip([c.name for c in bd.CASES], codes))
    assert seen == 0
    rx.kill()
