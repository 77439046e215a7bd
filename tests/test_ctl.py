"""exo-rt ctl: panel frames on real python-can buses (virtual in-process, udp_multicast across
processes in a private namespace), checked by an independent decoder (cantools) and the E2E
receive-side checker; status from a real Zenoh publisher."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import cantools
import pytest

from exo_rt.can.bus import BusConfig, open_bus
from exo_rt.can.codec import Codec
from exo_rt.can.dbcload import REFERENCE_DBC
from exo_rt.can.e2e import E2EChecker, E2EProfile, E2EProtector, E2EStatus
from exo_rt.cli import main

ROOT = Path(__file__).resolve().parents[1]
DB = cantools.database.load_file(str(REFERENCE_DBC["fd"]))
PANEL = DB.get_message_by_name("Panel")


def collect(channel: str, argv: list[str]) -> tuple[int, list[can.Message]]:
    """Run ``exo-rt ctl ARGV`` in-process while a virtual bus on ``channel`` listens."""
    with can.Bus(interface="virtual", channel=channel) as rx:
        rc = main(["ctl", *argv])
        frames = []
        while (m := rx.recv(0.05)) is not None:
            frames.append(m)
    return rc, frames


def check_e2e(frames: list[can.Message]) -> list[E2EStatus]:
    checker = E2EChecker([E2EProfile.from_codec(Codec(PANEL))], age_budget=1000)
    return [checker.check(m.arbitration_id, bytes(m.data), i) for i, m in enumerate(frames)]


def buttons(frames: list[can.Message]) -> list[tuple[int, int, int, int]]:
    out = []
    for m in frames:
        d = DB.decode_message(m.arbitration_id, bytes(m.data))
        out.append((d["Enable"], d["Disable"], d["Reset"], d["EStop"]))
    return out


def counters(frames: list[can.Message]) -> list[int]:
    return [DB.decode_message(m.arbitration_id, bytes(m.data))["E2E_Counter"] for m in frames]


def virtual_args(channel: str, *extra: str) -> list[str]:
    return ["--bus-interface", "virtual", "--channel", channel, "--period-ms", "1", "--listen-ms", "0", *extra]


@pytest.mark.parametrize("action,bit", [("enable", 0), ("disable", 1), ("reset", 2)])
def test_edge_buttons_repeat_with_advancing_counter_then_release(action: str, bit: int) -> None:
    ch = f"ctl-{uuid.uuid4().hex}"
    rc, frames = collect(ch, [action, *virtual_args(ch, "--repeat", "4")])
    assert rc == 0
    assert [m.arbitration_id for m in frames] == [PANEL.frame_id] * 5
    assert all(m.is_fd == bool(PANEL.is_fd) and len(m.data) == PANEL.length for m in frames)
    pressed = tuple(1 if i == bit else 0 for i in range(4))
    assert buttons(frames) == [pressed] * 4 + [(0, 0, 0, 0)]
    c = counters(frames)
    mask = (1 << 8) - 1 if PANEL.is_fd else 15
    assert [(b - a) & mask for a, b in zip(c, c[1:])] == [1, 1, 1, 1]
    # the receive-side checker accepts every frame: the CRC and the counter are what the DBC says
    assert check_e2e(frames) == [E2EStatus.OK] * 5


def test_estop_is_a_level_and_is_not_released() -> None:
    ch = f"ctl-{uuid.uuid4().hex}"
    rc, frames = collect(ch, ["estop", *virtual_args(ch)])
    assert rc == 0
    assert buttons(frames) == [(0, 0, 0, 1)] * 5
    assert check_e2e(frames) == [E2EStatus.OK] * 5


def test_crc_is_the_dbc_scheme_computed_independently() -> None:
    ch = f"ctl-{uuid.uuid4().hex}"
    _, frames = collect(ch, ["reset", *virtual_args(ch, "--repeat", "1")])
    from crccheck.crc import Crc8Autosar  # CRC8H2F reference implementation (test dependency)

    for m in frames:
        data = bytearray(m.data)
        crc = data[0]
        data[0] = 0
        assert crc == Crc8Autosar.calc(PANEL.frame_id.to_bytes(2, "little") + bytes(data))


def test_continues_the_counter_of_a_panel_already_on_the_bus() -> None:
    ch = f"ctl-{uuid.uuid4().hex}"
    codec = Codec(PANEL)
    prot = E2EProtector(E2EProfile.from_codec(codec), first_counter=200)
    stop = threading.Event()
    sent: list[int] = []

    def hardware_panel() -> None:  # a released panel's heartbeat every 2 ms
        with can.Bus(interface="virtual", channel=ch) as bus:
            while not stop.is_set():
                data = prot.protect(codec.encode({n: 0 for n in codec.names}))
                sent.append(data[1])
                bus.send(can.Message(arbitration_id=PANEL.frame_id, data=data, is_fd=True))
                time.sleep(0.002)

    with can.Bus(interface="virtual", channel=ch) as rx:
        th = threading.Thread(target=hardware_panel)
        th.start()
        try:
            time.sleep(0.02)
            rc = main(["ctl", "enable", "--bus-interface", "virtual", "--channel", ch,
                       "--period-ms", "1", "--listen-ms", "30", "--repeat", "2"])
        finally:
            stop.set()
            th.join()
        frames = [m for m in iter(lambda: rx.recv(0.05), None)]
    assert rc == 0
    ctl = [m for m in frames if buttons([m])[0][0] == 1]
    assert len(ctl) == 2
    first = frames.index(ctl[0])
    before = [m for m in frames[:first] if buttons([m])[0] == (0, 0, 0, 0)]
    # the press jumps half the counter range past the last panel frame heard before it ...
    assert counters(ctl)[0] == (counters(before)[-1] + 1 + 127) & 0xFF
    # ... so the daemon's checker accepts every frame of both interleaved senders
    assert set(check_e2e(frames)) <= {E2EStatus.OK, E2EStatus.SKIPPED}


def test_config_selects_the_bus_carrying_the_panel() -> None:
    # shipped exo7-virtual: left = virtual "exo7_left"; Panel's DBC Bus attribute is "left"
    rc, frames = collect("exo7_left", ["enable", "--config", "exo7-virtual",
                                       "--period-ms", "1", "--listen-ms", "0", "--repeat", "2"])
    assert rc == 0 and buttons(frames) == [(1, 0, 0, 0)] * 2 + [(0, 0, 0, 0)]


@pytest.mark.parametrize("argv,needle", [
    (["enable"], "no bus: give --config FILE or --bus-interface"),
    (["enable", "--config", "/nonexistent/daemon.toml"], "/nonexistent/daemon.toml: config file not found"),
    (["enable", "--config", "exo9"], "exo9: neither a config file nor a shipped config; shipped: "),
    (["enable", "--bus", "left", "--bus-interface", "virtual"], "--bus names a bus of --config"),
    (["enable", "--channel", "can0"], "--channel/--fd need --bus-interface"),
    (["enable", "--config", str(ROOT / "exo_rt/data/configs/exo7-virtual.toml"), "--bus", "middle"],
     "--bus 'middle': the config has buses ['left', 'right']"),
    (["enable", "--bus-interface", "virtual", "--dbc", str(ROOT / "exo_rt/data/dbc/exo7_fd.map.toml")], "--dbc"),
])
def test_bad_arguments_name_the_problem(argv: list[str], needle: str, capsys: pytest.CaptureFixture) -> None:
    assert main(["ctl", *argv]) == 2
    assert needle in capsys.readouterr().err


def test_udp_multicast_is_refused_outside_a_private_namespace() -> None:
    res = subprocess.run([sys.executable, "-m", "exo_rt.cli", "ctl", "estop", "--bus-interface", "udp_multicast"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "refusing udp_multicast outside a private network namespace" in res.stderr


def test_heartbeat_sends_released_frames_for_the_given_time() -> None:
    ch = f"ctl-{uuid.uuid4().hex}"
    rc, frames = collect(ch, ["heartbeat", *virtual_args(ch, "--seconds", "0.05")])
    assert rc == 0 and len(frames) >= 3
    assert set(buttons(frames)) == {(0, 0, 0, 0)}
    assert set(check_e2e(frames)) == {E2EStatus.OK}


@pytest.mark.netns
def test_across_processes_in_a_private_namespace(tmp_path: Path) -> None:
    from exo_rt.can.netns import NetnsSession

    listener = tmp_path / "listen.py"
    listener.write_text(
        "import can, sys\n"
        "from exo_rt.can.bus import BusConfig, open_bus\n"
        "port = open_bus(BusConfig('x', 'udp_multicast', fd=True))\n"
        "print('READY', flush=True)\n"
        "n = 0\n"
        "while n < 6:\n"
        "    m = port.recv(10.0)\n"
        "    if m is None: break\n"
        "    print(m.arbitration_id, bytes(m.data).hex(), flush=True); n += 1\n"
        "port.shutdown()\n")
    with NetnsSession() as ns:
        rx = ns.spawn([sys.executable, str(listener)], name="rx")
        rx.wait_for_output("READY", timeout=30)
        ctl = ns.spawn([sys.executable, "-m", "exo_rt.cli", "ctl", "reset", "--bus-interface", "udp_multicast",
                        "--fd", "--listen-ms", "0"], name="ctl")
        assert ctl.wait(timeout=60) == 0, ctl.errors()
        assert rx.wait(timeout=30) == 0, rx.errors()
        lines = rx.output().split()[1:]
    frames = [can.Message(arbitration_id=int(i), data=bytes.fromhex(d), is_fd=True)
              for i, d in zip(lines[::2], lines[1::2])]
    assert buttons(frames) == [(0, 0, 1, 0)] * 5 + [(0, 0, 0, 0)]
    assert check_e2e(frames) == [E2EStatus.OK] * 6


def test_status_prints_lifecycle_and_counters_from_telemetry() -> None:
    from exo_rt.telemetry import TelemetryPublisher
    from exo_rt.telemetry.testing import exo7_layout, free_port, loopback_config

    port = free_port()
    tel = TelemetryPublisher(loopback_config(port), "exo7-test", exo7_layout(), cycle_hz=1000.0)
    proc = subprocess.Popen([sys.executable, "-m", "exo_rt.cli", "ctl", "status", "--device", "exo7-test",
                             "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "20"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert tel.wait_for_subscribers("health", timeout=20)
        assert tel.wait_for_subscribers("events", timeout=20)
        tel.event("transition", cycle=1234, old="ready", new="running", reason="operator enable")
        for k in range(0, 3000, 500):
            tel.offer_health(k, k * 1e-3, "running", 2)
            tel.offer_timing(k, k * 1e-3, 1e-3, 2e-5, 1.5e-4, 7)
            tel.flush()
        out, err = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        tel.close()
    assert proc.returncode == 0, err
    assert "device exo7-test: lifecycle running" in out
    assert "faults 2" in out and "overruns 7" in out
    assert "transition cycle=1234 old=ready new=running reason=operator enable" in out


def test_status_without_a_daemon_says_so() -> None:
    from exo_rt.telemetry.testing import free_port

    res = subprocess.run([sys.executable, "-m", "exo_rt.cli", "ctl", "status", "--connect",
                          f"tcp/127.0.0.1:{free_port()}", "--timeout", "0.5"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 1
    assert "no telemetry from device '*'" in res.stderr
