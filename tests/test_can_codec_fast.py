"""Fast paths of the codec and E2E: struct plans, sign bias, dropped saturation, specialised CRC."""

from __future__ import annotations

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_rt.can.codec import Codec, DecodeStatus
from exo_rt.can.dbcload import REFERENCE_DBC, load_dbc
from exo_rt.can.e2e import E2EProfile, crc8h2f, find_e2e_signals

DBS = {name: load_dbc(path) for name, path in REFERENCE_DBC.items()}
MESSAGES = [(name, m) for name, db in DBS.items() for m in db.messages]
E2E = [(name, m) for name, m in MESSAGES if not m.is_multiplexed()]


def _ref_crc(p: E2EProfile, data: bytes) -> int:
    k = p.crc.byte_index()
    assert k is not None
    return crc8h2f(p.data_id + data, len(p.data_id) + k)


@pytest.mark.parametrize(("layout", "msg"), E2E, ids=lambda x: getattr(x, "name", x))
@settings(max_examples=40, deadline=None)
@given(seed=st.binary(min_size=64, max_size=64))
def test_specialised_crc_equals_plain_table_loop(layout: str, msg, seed: bytes) -> None:
    p = E2EProfile.from_codec(Codec(msg))
    data = seed[:msg.length]
    assert p.compute_crc(data) == _ref_crc(p, data)
    assert p.compute_crc(bytearray(data)) == _ref_crc(p, data)


def test_crc_ignores_its_own_byte_and_covers_every_other() -> None:
    msg = DBS["fd"].get_message_by_name("MotionL")  # 32 bytes, even
    codec = Codec(msg)
    p = E2EProfile.from_codec(codec)
    k = p.crc.byte_index()
    base = bytes(range(msg.length))
    for i in range(msg.length):
        flipped = bytearray(base)
        flipped[i] ^= 0x5A
        same = p.compute_crc(bytes(flipped)) == p.compute_crc(base)
        assert same == (i == k), i


def test_wrong_length_payload_still_gets_a_crc() -> None:
    p = E2EProfile.from_codec(Codec(DBS["classic"].get_message_by_name("SYNC")))
    assert p.compute_crc(b"\x00\x01") == crc8h2f(p.data_id + b"\x00\x01", len(p.data_id))


@pytest.mark.parametrize(("layout", "msg"), MESSAGES, ids=lambda x: getattr(x, "name", x))
def test_range_ends_encode_like_cantools(layout: str, msg) -> None:
    """Where saturation after rounding was left out, the range ends must still fit (and match)."""
    codec = Codec(msg)
    if msg.is_multiplexed():
        pytest.skip("pages: covered by tests/test_can_codec.py")
    for end in (0, 1):
        values = {s.name: (s.lo, s.hi)[end] for s in codec.signals}
        assert codec.encode(values) == msg.encode(values), values


def test_decode_into_returns_status_members() -> None:
    codec = Codec(DBS["fd"].get_message_by_name("DriveFb_torso"))
    out = [0.0] * len(codec.names)
    data = codec.encode({n: 0 for n in codec.names})
    assert codec.decode_into(data, out) is DecodeStatus.OK
    assert codec.decode_into(data[:-1], out) is DecodeStatus.BAD_LENGTH


def test_struct_plan_used_for_all_aligned_frames() -> None:
    cuff = Codec(DBS["fd"].get_message_by_name("CuffL"))  # six byte-aligned Motorola fields
    assert "_sbe.unpack" in cuff.source["decode_into"] and "_fb" not in cuff.source["decode_into"]
    assert "_sbe.pack" in cuff.source["encode_seq"]
    fb = Codec(DBS["fd"].get_message_by_name("DriveFb_torso"))  # mostly odd widths: shift/mask
    assert "_fb(data" in fb.source["decode_into"]


MIXED_DBC = """VERSION ""
NS_ :
BS_:
BU_: A
BO_ 10 Mixed: 8 A
 SG_ A8 : 0|8@1- (1,0) [-128|127] "" A
 SG_ B16 : 8|16@1- (0.5,0) [-16384|16383.5] "" A
 SG_ C32 : 24|32@1+ (1,0) [0|4294967295] "" A
 SG_ D3 : 56|3@1- (1,0) [-4|3] "" A
 SG_ E5 : 59|5@1+ (2,1) [1|63] "" A
"""


@settings(max_examples=200, deadline=None)
@given(data=st.binary(min_size=8, max_size=8))
def test_struct_and_shift_mask_mixed_decode_like_cantools(data: bytes) -> None:
    msg = cantools.database.load_string(MIXED_DBC, database_format="dbc").get_message_by_name("Mixed")
    codec = Codec(msg)
    assert "_sle.unpack" in codec.source["decode_into"] and "_fb(data" in codec.source["decode_into"]
    ref = msg.decode(data, decode_choices=False, scaling=True)
    assert codec.decode(data) == ref
    got = codec.decode(data)
    assert codec.encode(got) == msg.encode(got, strict=False)
