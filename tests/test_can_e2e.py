"""E2E: counter + CRC8H2F on send, classification and per-node counts on receive."""

from __future__ import annotations


import can
import crccheck.crc
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_rt.can.codec import Codec
from exo_rt.can.dbcload import cycle_time_ms, load_dbc, reference_dbc
from exo_rt.can.e2e import (E2EChecker, E2EError, E2EProfile, E2EProtector, E2EStatus,
                            budgets_from_cycle_times, crc8h2f)

from vendor_dbc import load_vendor
FD = reference_dbc("fd")
CLASSIC = reference_dbc("classic")


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=64))
def test_crc_matches_crccheck_autosar_crc8h2f(data: bytes) -> None:
    assert crc8h2f(data) == crccheck.crc.Crc8Autosar.calc(data)


def test_crc_check_value() -> None:
    assert crc8h2f(b"123456789") == 0xDF  # AUTOSAR SWS CRC library check value of CRC8H2F


def _setup(db, name: str):
    codec = Codec(db.get_message_by_name(name))
    profile = E2EProfile.from_codec(codec)
    return codec, profile, E2EProtector(profile)


def _fb_values(codec: Codec, pos: float) -> dict[str, float]:
    v = {n: 0 for n in codec.names}
    v.update(Status=3, Position=pos)
    return v


def test_sequence_is_classified_and_counted_per_node() -> None:
    codec, profile, tx = _setup(FD, "DriveFb_knee_l")
    rx = E2EChecker([profile])
    node = codec.frame_id >> 5
    frames = [tx.protect(codec.encode(_fb_values(codec, 0.01 * k))) for k in range(10)]
    assert [rx.check(codec.frame_id, frames[k], cycle=k) for k in range(3)] == [E2EStatus.OK] * 3
    assert rx.check(codec.frame_id, frames[2], cycle=2) == E2EStatus.REPEATED  # duplicate, same cycle
    assert rx.check(codec.frame_id, frames[2], cycle=3) == E2EStatus.STALE  # frozen sender
    assert rx.check(codec.frame_id, frames[6], cycle=6) == E2EStatus.SKIPPED  # 3, 4, 5 lost
    bad = bytearray(frames[7])
    bad[5] ^= 0x10
    assert rx.check(codec.frame_id, bytes(bad), cycle=7) == E2EStatus.CORRUPTED
    assert rx.check(codec.frame_id, frames[7][:-1], cycle=7) == E2EStatus.CORRUPTED
    assert rx.check(codec.frame_id, frames[7], cycle=7) == E2EStatus.OK
    c = rx.counters[node]
    assert (c.ok, c.repeated, c.stale, c.skipped, c.lost, c.corrupted) == (4, 1, 1, 1, 3, 2)
    assert codec.decode(frames[7])["Position"] == pytest.approx(0.07)


def test_payload_on_the_wrong_frame_id_fails_crc() -> None:
    codec_a, prof_a, tx_a = _setup(CLASSIC, "DriveCmd_hip_l")
    codec_b, prof_b, _ = _setup(CLASSIC, "DriveCmd_knee_l")
    assert codec_a.length == codec_b.length  # same layout, only the id differs
    rx = E2EChecker([prof_a, prof_b])
    frame = tx_a.protect(codec_a.encode({"E2E_CRC": 0, "E2E_Counter": 0, "Mode": 1, "Enable": 1, "Setpoint": 5}))
    assert rx.check(codec_b.frame_id, frame, cycle=0) == E2EStatus.CORRUPTED
    assert rx.check(codec_a.frame_id, frame, cycle=0) == E2EStatus.OK
    assert rx.counters[codec_b.frame_id >> 5].corrupted == 1
    assert rx.counters[codec_a.frame_id >> 5].corrupted == 0


def test_four_bit_counter_wraps_without_false_skips() -> None:
    codec, profile, tx = _setup(CLASSIC, "DriveFb_ankle_r")
    rx = E2EChecker([profile])
    statuses = [rx.check(codec.frame_id, tx.protect(codec.encode(_fb_values(codec, 0.0))), cycle=k)
                for k in range(40)]
    assert statuses == [E2EStatus.OK] * 40
    assert rx.last_counter(codec.frame_id) == 39 % 16


def test_sync_cycle_is_its_counter_with_16_bits() -> None:
    codec, profile, tx = _setup(FD, "SYNC")
    assert profile.counter.length == 16
    tx.counter = 0xFFFE
    rx = E2EChecker([profile])
    out = [tx.protect(codec.encode({"E2E_CRC": 0, "Cycle": 0})) for _ in range(3)]
    assert [codec.decode(f)["Cycle"] for f in out] == [0xFFFE, 0xFFFF, 0]
    assert [rx.check(codec.frame_id, f, cycle=k) for k, f in enumerate(out)] == [E2EStatus.OK] * 3


def test_slow_frames_get_a_larger_age_budget_and_overdue_is_counted() -> None:
    # classic: SYNC every 2 ms, motion sensors every 4 ms -> budget 2 cycles
    sync = CLASSIC.get_message_by_name("SYNC")
    motion = CLASSIC.get_message_by_name("Motion_knee_r")
    budgets = budgets_from_cycle_times({m.frame_id: cycle_time_ms(m) for m in CLASSIC.messages},
                                       cycle_time_ms(sync))
    assert budgets[motion.frame_id] == 2
    codec, profile, tx = _setup(CLASSIC, "Motion_knee_r")
    rx = E2EChecker([profile], age_budget=budgets)
    f0 = tx.protect(codec.encode({n: 0 for n in codec.names}))
    assert rx.check(codec.frame_id, f0, cycle=10) == E2EStatus.OK
    assert rx.check(codec.frame_id, f0, cycle=11) == E2EStatus.REPEATED  # still within 4 ms
    assert rx.check(codec.frame_id, f0, cycle=12) == E2EStatus.STALE
    assert rx.overdue(12) == []
    assert rx.overdue(13) == [codec.frame_id]
    assert rx.counters[codec.frame_id >> 5].overdue == 1


def test_open_actuator_layout_with_non_leading_counter() -> None:
    db = load_vendor("open_actuator.dbc")
    codec = Codec(db.get_message_by_name("ControlCmd"))
    profile = E2EProfile.from_codec(codec)
    assert profile.counter.length == 4 and profile.crc.byte_index() == 0
    tx, rx = E2EProtector(profile), E2EChecker([profile])
    vals = {n: 0 for n in codec.names}
    frames = [tx.protect(codec.encode({**vals, "TorqueCommand_8": 1.0})) for _ in range(3)]
    assert [codec.decode(f)["Counter_CMD1"] for f in frames] == [0, 1, 2]
    assert [rx.check(codec.frame_id, f, cycle=k) for k, f in enumerate(frames)] == [E2EStatus.OK] * 3


def test_messages_without_e2e_signals_are_named_in_the_error() -> None:
    codec = Codec(FD.get_message_by_name("DriveDiag_hip_r"))
    with pytest.raises(E2EError, match="DriveDiag_hip_r"):
        E2EProfile.from_codec(codec)


def test_every_shipped_frame_except_diagnostics_is_protected() -> None:
    for db in (FD, CLASSIC):
        for msg in db.messages:
            if msg.name.startswith("DriveDiag_"):
                continue
            E2EProfile.from_codec(Codec(msg))  # raises if counter or CRC is missing


def test_over_a_virtual_bus_unknown_ids_and_garbage_never_raise() -> None:
    codec, profile, tx = _setup(FD, "CuffL")
    rx = E2EChecker([profile])
    with can.Bus(interface="virtual", channel="e2e-test", fd=True) as a, \
            can.Bus(interface="virtual", channel="e2e-test", fd=True) as b:
        vals = {n: 0 for n in codec.names}
        for k in range(5):
            vals["Moment_thigh_l"] = 1.5 * k
            a.send(can.Message(arbitration_id=codec.frame_id, data=tx.protect(codec.encode(vals)),
                               is_extended_id=False, is_fd=True))
        a.send(can.Message(arbitration_id=0x7FF, data=b"\x01\x02", is_extended_id=False))
        a.send(can.Message(arbitration_id=codec.frame_id, data=b"\xff" * 12, is_extended_id=False, is_fd=True))
        got = []
        for _ in range(7):
            msg = b.recv(timeout=1.0)
            assert msg is not None
            got.append(rx.check(msg.arbitration_id, msg.data, cycle=len(got)))
    assert got == [E2EStatus.OK] * 5 + [E2EStatus.UNKNOWN_ID, E2EStatus.CORRUPTED]
