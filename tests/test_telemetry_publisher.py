"""Publisher behaviour: drop-and-count, never blocking on a stuck subscriber, disabled no-op,
info queryable and liveliness, config and payload errors that name the problem."""

from __future__ import annotations

import signal
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from exo_rt.telemetry.config import TelemetryConfig, TelemetryConfigError
from exo_rt.telemetry.encoding import DecodeError, decode_records, encode_records
from exo_rt.telemetry.publisher import TelemetryPublisher, file_identity, text_identity
from exo_rt.telemetry.schema import Layout, dtype_for
from exo_rt.telemetry.subscriber import TelemetrySubscriber, alive_devices, query_info
from exo_rt.telemetry.testing import (
    cli_command, exo7_layout, free_port, loopback_config, running, wait_for_line,
)
from exo_rt.telemetry.zenoh_config import ZenohConfigError, ZenohSettings, tool_settings

Z7 = np.zeros(7)


def _offer(pub: TelemetryPublisher, seq: int, arr: np.ndarray = Z7) -> bool:
    return pub.offer_state(seq, seq * 1e-3, arr, arr, arr, arr, arr, arr, arr, arr)


def test_full_ring_drops_and_counts_and_close_flushes_the_rest() -> None:
    port = free_port()
    cfg = loopback_config(port, buffer=8, flush_ms=1000)  # drain only once a second
    lay = exo7_layout()
    pub = TelemetryPublisher(cfg, "exo-d", lay)
    try:
        with TelemetrySubscriber(tool_settings([f"tcp/127.0.0.1:{port}"]), "exo-d",
                                 ("state",)) as sub:
            assert pub.wait_for_subscribers("state")
            accepted = [s for s in range(100) if _offer(pub, s)]
            st = pub.stats()["state"]
            assert st["offered"] == 100
            assert st["dropped"] == 100 - len(accepted)
            assert st["dropped"] >= 100 - 8 * 3  # at most a couple of drains could have run
            pub.close()  # publishes what the ring still holds
            got: list[int] = []
            while len(got) < len(accepted):
                msg = sub.get(timeout=10)
                assert msg is not None, f"received {got}, expected {accepted}"
                got.extend(int(s) for s in msg.records["seq"])
            assert got == accepted
    finally:
        pub.close()


def test_stuck_subscriber_never_blocks_the_producer(tmp_path: Path) -> None:
    port = free_port()
    lay = Layout(64, 64)  # ~4.6 kB a sample so the stopped reader's socket fills quickly
    cfg = loopback_config(port, buffer=256)
    z = np.zeros(64)
    n = 3000
    with TelemetryPublisher(cfg, "exo-s", lay) as pub, \
            running(cli_command("echo", "state", "--connect", f"tcp/127.0.0.1:{port}",
                                "--device", "exo-s"), tmp_path / "out.jsonl") as reader:
        wait_for_line(reader, "ready")
        assert pub.wait_for_subscribers("state")
        reader.send_signal(signal.SIGSTOP)  # a subscriber that stops reading entirely
        try:
            returned = 0
            for seq in range(n):
                pub.offer_state(seq, float(seq), z, z, z, z, z, z, z, z)
                returned += 1
                if seq % 4 == 0:
                    time.sleep(0.001)
            mid = pub.stats()["state"]
            pub.event("still_alive", cycle=n)
            assert pub.flush(timeout=20), pub.stats()
        finally:
            reader.send_signal(signal.SIGCONT)
        st = pub.stats()["state"]
    assert returned == n
    assert st["offered"] == n
    assert st["published"] + st["dropped"] == n  # every sample is either sent or counted
    assert mid["published"] > 0  # the drain kept going while the subscriber was stuck
    assert pub.stats()["put_errors"] == 0


def test_disabled_is_a_noop_that_opens_nothing() -> None:
    port = free_port()
    cfg = TelemetryConfig.from_dict({"enabled": False,
                                     "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]}})
    pub = TelemetryPublisher(cfg, "exo-off", exo7_layout())
    assert _offer(pub, 0) is False
    assert pub.offer_adapt(0, 0.0, np.zeros(4), np.zeros(4), Z7) is False
    assert pub.offer_timing(0, 0.0, 1e-3, 0.0, 0.0, 0) is False
    assert pub.offer_bus(0, 0.0, 0.1, 1, 1, 0, 0) is False
    assert pub.offer_health(0, 0.0, "IDLE", 0) is False
    assert pub.event("boot") is False
    with socket.socket() as s:  # the port is still free: no Zenoh session listens on it
        s.bind(("127.0.0.1", port))
    pub.close()
    pub.close()


def test_info_queryable_and_alive_token(tmp_path: Path) -> None:
    port = free_port()
    dbc = tmp_path / "bus.dbc"
    dbc.write_text("VERSION \"1\"\n")
    info = {"config": text_identity("[loop]\nrate_hz = 1000\n"),
            "model": {"name": "exo7", "sha256": "ab" * 32}, "dbc": [file_identity(dbc)]}
    tool = tool_settings([f"tcp/127.0.0.1:{port}"])
    pub = TelemetryPublisher(loopback_config(port), "exo-i", exo7_layout(), info=info)
    session = tool.open()
    try:
        got = query_info(session, "exo-i", timeout=5)
        assert len(got) == 1
        assert got[0]["config"]["text"].startswith("[loop]")
        assert len(got[0]["config"]["sha256"]) == 64
        assert got[0]["dbc"][0]["sha256"] == file_identity(dbc)["sha256"]
        assert got[0]["layout"]["joint_names"][1] == "hip_l"
        assert got[0]["schema_version"] == 1
        assert alive_devices(session, timeout=5) == ["exo-i"]
        pub.close()
        deadline = time.monotonic() + 10
        while alive_devices(session, timeout=1) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert alive_devices(session, timeout=1) == []
    finally:
        pub.close()
        session.close()


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ({"rate": {}}, "telemetry: unknown key(s) ['rate']"),
        ({"rates": {"stat": 10}}, "telemetry.rates.stat"),
        ({"rates": {"state": -1}}, "telemetry.rates.state"),
        ({"buffer": 1000}, "telemetry.buffer = 1000: must be a power of two"),
        ({"flush_ms": 0}, "telemetry.flush_ms"),
        ({"zenoh": {"mode": "router2"}}, "telemetry.zenoh.mode"),
        ({"zenoh": {"listen": "tcp/127.0.0.1:1"}}, "telemetry.zenoh.listen must be a list"),
        ({"zenoh": {"listen": ["tcp/127.0.0.1"]}}, "has no port"),
        ({"zenoh": {"connect": ["foo/1.2.3.4:5"]}}, "protocol 'foo'"),
        ({"zenoh": {"mode": "client"}}, "telemetry.zenoh.connect: client mode needs"),
        ({"zenoh": {"tls": {"root_ca_certificate": "/nonexistent.pem"}}},
         "telemetry.zenoh.tls.root_ca_certificate"),
        ({"zenoh": {"multicast_scouting": "yes"}}, "telemetry.zenoh.multicast_scouting"),
        ({"zenoh": {"scouting": True}}, "telemetry.zenoh: unknown key(s) ['scouting']"),
    ],
)
def test_config_errors_name_the_key(table: dict, needle: str) -> None:
    with pytest.raises((TelemetryConfigError, ZenohConfigError)) as exc:
        TelemetryConfig.from_dict(table)
    assert needle in str(exc.value)


def test_rate_above_control_rate_is_refused_with_the_key() -> None:
    cfg = TelemetryConfig.from_dict({"rates": {"timing": 2000}})
    with pytest.raises(TelemetryConfigError, match=r"telemetry.rates.timing = 2000.0 Hz exceeds"):
        TelemetryPublisher(cfg, "exo-x", exo7_layout(), cycle_hz=1000)


def test_default_zenoh_config_stays_on_loopback_without_scouting() -> None:
    conf = TelemetryConfig.from_dict({}).zenoh.to_zenoh()
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("listen/endpoints") == '["tcp/127.0.0.1:7447"]'
    assert conf.get_json("mode") == '"peer"'
    client = ZenohSettings.from_dict({"mode": "client", "connect": ["tcp/10.0.0.1:7447"]})
    assert client.listen == () and client.to_zenoh().get_json("scouting/multicast/enabled") == "false"


def test_bad_device_id_is_refused() -> None:
    with pytest.raises(ValueError, match="device id 'a/b'"):
        TelemetryPublisher(TelemetryConfig.from_dict({"enabled": False}), "a/b", exo7_layout())


def test_payload_roundtrip_and_clear_decode_errors() -> None:
    lay = exo7_layout()
    recs = np.zeros(3, dtype_for("state", lay))
    recs["seq"] = [5, 6, 7]
    recs["q"][1] = np.pi
    payload = encode_records("state", recs, lay)
    hdr, back = decode_records(payload)
    assert hdr.key == "state" and hdr.count == 3 and hdr.layout.n_joints == 7
    assert back.tobytes() == recs.tobytes()
    with pytest.raises(DecodeError, match="bad magic"):
        decode_records(b"XXXX" + payload[4:])
    with pytest.raises(DecodeError, match="schema version 9"):
        decode_records(payload[:4] + b"\x09\x00" + payload[6:])
    with pytest.raises(DecodeError, match="body of"):
        decode_records(payload[:-1])
    with pytest.raises(DecodeError, match="shorter than the header"):
        decode_records(payload[:10])


def test_cli_rejects_bad_arguments() -> None:
    import subprocess

    r = subprocess.run(cli_command("echo", "stat"), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown key 'stat'" in r.stderr
    r = subprocess.run(cli_command("echo", "state", "--connect", "tcp/localhost"),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "command line.connect" in r.stderr and "no port" in r.stderr
    r = subprocess.run(cli_command("echo", "state", "--count", "0"), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "'0' must be > 0" in r.stderr


@pytest.mark.parametrize("key", ["state", "adapt"])
def test_one_write_of_the_record_vectors_matches_the_field_writes(key: str) -> None:
    """``write_floats`` (one concatenation into the record's float block: the control thread's
    offer_state and offer_adapt) against ``write_fields`` (one assignment per field) bit for
    bit: the same array objects offered again (the daemon's case), new objects, NaN / ±inf /
    -0.0, and the inputs the block cannot take (a scalar, a list, a vector of another length:
    field by field, broadcast or refused as before)."""
    from exo_rt.telemetry.publisher import _Ring, write_fields, write_floats

    lay = exo7_layout()
    fast, ref = _Ring(key, lay, 16, 1), _Ring(key, lay, 16, 1)
    sizes = fast.lengths
    assert fast.floats is not None and fast.floats.shape == (16, sum(sizes))
    rng = np.random.default_rng(3)
    arrays = tuple(np.zeros(s) for s in sizes)
    for i in range(48):
        if i % 3 == 0:
            arrays = tuple(rng.normal(size=s) for s in sizes)  # new objects
        for a in arrays:
            a[:] = rng.normal(size=a.size)
            a[rng.integers(0, a.size)] = (np.nan, np.inf, -np.inf, -0.0, 1e300)[i % 5]
        values: tuple = arrays
        if i % 8 == 5:
            values = (*arrays[:3], 2.5, *arrays[4:])  # a scalar: broadcast into its field
        elif i % 8 == 6:
            values = (*arrays[:-1], list(arrays[-1]))  # a list
        write_floats(fast, i % 16, values)
        write_fields(ref, i % 16, values)
        assert fast.buf.tobytes() == ref.buf.tobytes(), i
    assert len(fast.valid) == len(sizes)  # the block was used (positive control of the fast path)
    with pytest.raises(ValueError):
        write_floats(fast, 0, (*arrays[:-1], np.zeros(sizes[-1] - 1)))
    with pytest.raises(ValueError):
        write_fields(ref, 0, (*arrays[:-1], np.zeros(sizes[-1] - 1)))
