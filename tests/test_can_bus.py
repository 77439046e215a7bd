"""Bus config parsing, the loop-safe CanPort on real python-can virtual buses, and the refusal of
udp_multicast in the machine's own network namespace."""

from __future__ import annotations

import struct

import can
import pytest

from exo_rt.can.bus import (CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_RESTARTED, BusConfig,
                            BusConfigError, bus_kwargs, open_bus, parse_buses)
from exo_rt.can.netns import in_private_netns


def _virtual(name: str, channel: str, **kw) -> BusConfig:
    return BusConfig.from_dict({"name": name, "interface": "virtual", "channel": channel, **kw})


def test_config_parses_fd_bus_and_options() -> None:
    cfg = BusConfig.from_dict({"name": "legs", "interface": "socketcan", "channel": "can0",
                               "bitrate": 1_000_000, "data_bitrate": 5_000_000, "fd": True,
                               "options": {"receive_own_messages": False}})
    assert (cfg.fd, cfg.bitrate, cfg.data_bitrate) == (True, 1_000_000, 5_000_000)
    kw = bus_kwargs(cfg)
    assert kw == {"interface": "socketcan", "channel": "can0", "fd": True,
                  "receive_own_messages": False}


@pytest.mark.parametrize("table, words", [
    ({"interface": "virtual"}, ["missing key 'name'"]),
    ({"name": "a"}, ["'a'", "missing key 'interface'"]),
    ({"name": "a", "interface": "virtual", "bitrate": "1M"}, ["'bitrate'", "int"]),
    ({"name": "a", "interface": "virtual", "bitrate": True}, ["'bitrate'"]),
    ({"name": "a", "interface": "virtual", "data_bitrate": 5_000_000}, ["'data_bitrate'", "fd"]),
    ({"name": "a", "interface": "virtual", "fd": True, "data_bitrate": 500}, ["below"]),
    ({"name": "a", "interface": "virtual", "bitrat": 5}, ["unknown key", "bitrat"]),
    ({"name": "a", "interface": "virtual", "options": {"fd": True}}, ["options", "fd"]),
])
def test_config_errors_name_the_key(table: dict, words: list[str]) -> None:
    with pytest.raises(BusConfigError) as err:
        BusConfig.from_dict(table, where="[[bus]] #2")
    for w in ["[[bus]] #2", *words]:
        assert w in str(err.value)


def test_duplicate_bus_names_rejected() -> None:
    t = {"name": "a", "interface": "virtual"}
    with pytest.raises(BusConfigError, match="'a' used twice"):
        parse_buses([t, dict(t)])


def test_virtual_1khz_22_frames_per_cycle_in_order() -> None:
    with open_bus(_virtual("tx", "t1")) as tx, open_bus(_virtual("rx", "t1")) as rx:
        msgs = [can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=bytearray(8))
                for i in range(22)]
        seq = 0
        got: list[int] = []
        for _cycle in range(1000):
            for m in msgs:
                struct.pack_into("<I", m.data, 0, seq)
                assert tx.send(m)
                seq += 1
            frames = rx.drain(64)
            got.extend(struct.unpack_from("<I", f.data)[0] for f in frames)
        assert got == list(range(22_000))
        assert (tx.stats.sent, rx.stats.received, rx.stats.error_frames) == (22_000, 22_000, 0)


def test_error_frames_become_events_not_data() -> None:
    with open_bus(_virtual("tx", "t2")) as tx, open_bus(_virtual("rx", "t2")) as rx:
        tx.send(can.Message(arbitration_id=1, data=b"\x01"))
        tx.send(can.Message(arbitration_id=CAN_ERR_CRTL, is_error_frame=True, data=bytes([0, 4, 0, 0, 0, 0, 0, 0])))
        tx.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, data=bytes(8)))
        tx.send(can.Message(arbitration_id=2, data=b"\x02"))
        frames = rx.drain()
        assert [f.arbitration_id for f in frames] == [1, 2]
        assert rx.bus_off
        events = rx.pop_events()
        assert [e.kind for e in events] == ["controller", "bus_off"]
        assert events[0].data[1] == 4
        assert (rx.stats.error_frames, rx.stats.bus_off, rx.stats.received) == (2, 1, 2)
        tx.send(can.Message(arbitration_id=CAN_ERR_RESTARTED, is_error_frame=True, data=bytes(8)))
        assert rx.recv(0.0) is None and not rx.bus_off


def test_event_buffer_is_bounded_and_counts_drops() -> None:
    with open_bus(_virtual("tx", "t3")) as tx, open_bus(_virtual("rx", "t3"), event_capacity=4) as rx:
        for _ in range(10):
            tx.send(can.Message(arbitration_id=CAN_ERR_CRTL, is_error_frame=True, data=bytes(8)))
        assert rx.drain() == []
        assert len(rx.pop_events()) == 4
        assert (rx.stats.error_frames, rx.stats.events_dropped) == (10, 6)


def test_failed_send_is_counted_not_raised() -> None:
    port = open_bus(_virtual("tx", "t4"))
    port.bus.shutdown()  # the interface underneath goes away while the loop keeps sending
    assert port.send(can.Message(arbitration_id=0x10, data=b"\x00")) is False
    assert port.send(can.Message(arbitration_id=0x11, data=b"\x00")) is False
    assert (port.stats.sent, port.stats.send_failed) == (0, 2)
    ev = port.pop_events()
    assert [e.kind for e in ev] == ["send_failed", "send_failed"] and "0x11" in ev[1].detail
    port.shutdown()


def test_unknown_interface_error_names_bus() -> None:
    with pytest.raises(BusConfigError, match="unknown interface|cannot open interface 'nosuch'"):
        open_bus(BusConfig(name="x", interface="nosuch"))


def test_udp_multicast_refused_in_root_namespace() -> None:
    assert not in_private_netns()
    cfg = BusConfig(name="bench", interface="udp_multicast")
    with pytest.raises(BusConfigError, match="refusing udp_multicast outside a private network"):
        open_bus(cfg)


def test_udp_multicast_receive_own_refused() -> None:
    cfg = BusConfig(name="b", interface="udp_multicast", options={"receive_own_messages": True})
    with pytest.raises(BusConfigError, match="receive_own_messages"):
        open_bus(cfg)
