"""Codec: bit-exact with cantools on every message of every shipped and vendor DBC, never wraps."""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from exo_rt.can.codec import Codec, CodecError, DecodeStatus, Policy, SignalRangeError
from exo_rt.can.dbcload import REFERENCE_DBC, load_dbc

from vendor_dbc import load_vendor, missing_reason, needs_vendor

VENDOR_FILES = {"odrive": "odrive-cansimple-0.5.6.dbc", "open_actuator": "open_actuator.dbc"}

# Our own small DBC for what the others lack together: multiplexing with big-endian and float
# signals, a 64-byte CAN FD frame, odd widths crossing bytes, scaled + offset signals.
MUX_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 100 Mux: 8 A
 SG_ Page M : 0|4@1+ (1,0) [0|2] "" B
 SG_ Head : 4|4@1+ (1,0) [0|15] "" B
 SG_ BigS m0 : 15|13@0- (0.5,-3) [-2051|2044.5] "" B
 SG_ LitS m0 : 24|21@1- (0.001,0.25) [-1000|1000] "" B
 SG_ Flt m1 : 32|32@1- (1,0) [0|0] "" B
 SG_ BigU m1 : 15|16@0+ (2,5) [5|131075] "" B
 SG_ Odd m2 : 9|7@1+ (3,1) [1|382] "" B
BO_ 2000 Fd64: 64 A
 SG_ F64 : 0|64@1- (1,0) [0|0] "" B
 SG_ Wide : 64|48@1- (1e-06,0) [0|0] "" B
 SG_ BigTail : 487|24@0+ (1,0) [0|16777215] "" B
 SG_ LastBit : 511|1@1+ (1,0) [0|1] "" B
BO_ 300 Big32: 6 A
 SG_ BigF : 7|32@0- (1,0) [0|0] "" B
 SG_ Cnt : 39|8@0+ (1,0) [0|255] "" B
BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","J1939PG","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","StandardCAN_FD","ExtendedCAN_FD";
BA_DEF_DEF_ "VFrameFormat" "StandardCAN";
BA_ "VFrameFormat" BO_ 2000 14;
SIG_VALTYPE_ 100 Flt : 1;
SIG_VALTYPE_ 2000 F64 : 2;
SIG_VALTYPE_ 300 BigF : 1;
"""


def _databases() -> dict[str, cantools.database.can.Database]:
    dbs = {name: load_dbc(path) for name, path in REFERENCE_DBC.items()}
    for name, file in VENDOR_FILES.items():  # without ../shared: their parameters skip (DB_PARAMS)
        if missing_reason(file) is None:
            dbs[name] = load_vendor(file)
    dbs["mux"] = cantools.database.load_string(MUX_DBC, database_format="dbc")
    return dbs


DBS = _databases()
CODECS = {name: [(m, Codec(m)) for m in db.messages] for name, db in DBS.items()}
DB_PARAMS = [pytest.param(n, marks=needs_vendor(VENDOR_FILES[n])) if n in VENDOR_FILES else n
             for n in sorted({*DBS, *VENDOR_FILES})]


def _same(a: float, b: float) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def _ref_decode(msg, data: bytes):
    try:
        return msg.decode(data, decode_choices=False)
    except cantools.database.DecodeError:
        return None


def _check_decode(msg, codec: Codec, data: bytes) -> None:
    ref = _ref_decode(msg, data)
    out = np.full(len(codec.names), np.nan)
    status = codec.decode_into(data, out)
    if ref is None:  # only an unknown multiplexer page makes cantools refuse a right-length frame
        assert status == DecodeStatus.BAD_MUX
        return
    assert status == DecodeStatus.OK
    ours = codec.decode(data)
    assert set(ours) == set(ref), msg.name
    for name, value in ref.items():
        assert _same(ours[name], value), (msg.name, name, data.hex(), ours[name], value)
        assert _same(float(out[codec.index[name]]), float(value)), (msg.name, name)


EDGE_BYTES = (0x00, 0xFF, 0x80, 0x7F, 0x55, 0xAA, 0x01)


@pytest.mark.parametrize("dbname", DB_PARAMS)
def test_decode_edge_payloads_every_message(dbname: str) -> None:
    for msg, codec in CODECS[dbname]:
        for b in EDGE_BYTES:
            _check_decode(msg, codec, bytes([b]) * msg.length)
        _check_decode(msg, codec, bytes(range(msg.length)))


@pytest.mark.parametrize("dbname", DB_PARAMS)
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_decode_random_payloads_match_cantools(dbname: str, data: st.DataObject) -> None:
    msg, codec = data.draw(st.sampled_from(CODECS[dbname]))
    payload = data.draw(st.binary(min_size=msg.length, max_size=msg.length))
    _check_decode(msg, codec, payload)


def _raw_strategy(sig) -> st.SearchStrategy:
    """Physical values exactly on the signal's raw grid, edges included."""
    if sig.is_float:
        width = 32 if sig.length == 32 else 64
        return st.floats(width=width, allow_nan=False, allow_infinity=False)
    lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
    raw = st.one_of(st.sampled_from([lo, hi, 0, min(max(1, lo), hi), max(lo, -1)]), st.integers(lo, hi))
    return raw.map(lambda r: r * sig.scale + sig.offset)


def _in_dbc_range(sig, value: float) -> bool:
    if sig.minimum is None or sig.maximum is None or (sig.minimum, sig.maximum) == (0, 0):
        return True
    return sig.minimum <= value <= sig.maximum


@pytest.mark.parametrize("dbname", DB_PARAMS)
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(data=st.data())
def test_encode_in_range_bytes_match_cantools(dbname: str, data: st.DataObject) -> None:
    msg, codec = data.draw(st.sampled_from(CODECS[dbname]))
    values: dict[str, float] = {}
    for sig in msg.signals:
        values[sig.name] = data.draw(_raw_strategy(sig), label=sig.name)
    if msg.is_multiplexed():
        mux = next(s for s in msg.signals if s.is_multiplexer)
        page = data.draw(st.sampled_from(sorted({i for s in msg.signals for i in (s.multiplexer_ids or [])})))
        values[mux.name] = page
        values = {n: v for n, v in values.items()
                  if msg.get_signal_by_name(n).multiplexer_ids in (None, []) or
                  page in msg.get_signal_by_name(n).multiplexer_ids}
    in_range = all(_in_dbc_range(msg.get_signal_by_name(n), v) for n, v in values.items())
    if not in_range:
        with pytest.raises(SignalRangeError, match=msg.name):
            codec.encode(values)
        return
    ref = msg.encode(values, strict=True)
    assert codec.encode(values) == ref, (msg.name, values)
    assert codec.clamped == 0
    # and back: decoding our bytes gives cantools' decode of the same bytes
    _check_decode(msg, codec, ref)


def test_every_shipped_message_compiles_and_is_fd_sized() -> None:
    for layout in ("fd", "classic"):
        for msg, codec in CODECS[layout]:
            assert codec.is_fd == (layout == "fd")
            assert codec.length <= (64 if layout == "fd" else 8)


def _drive_cmd(layout: str, joint: str, policy: Policy) -> Codec:
    msg = DBS[layout].get_message_by_name(f"DriveCmd_{joint}")
    return Codec(msg, policies={"Setpoint": policy})


@pytest.mark.parametrize("layout", ["fd", "classic"])
def test_setpoint_clamped_not_wrapped_and_reported(layout: str) -> None:
    codec = _drive_cmd(layout, "knee_l", Policy.CLAMP)
    base = {"E2E_CRC": 0, "E2E_Counter": 3, "Mode": 1, "Enable": 1}
    data = codec.encode({**base, "Setpoint": 4000.0})  # 40000 raw would wrap a 16-bit field
    assert codec.decode(data)["Setpoint"] == pytest.approx(3000.0)
    assert codec.clamped_names() == ("Setpoint",)
    data = codec.encode({**base, "Setpoint": -1e9})
    assert codec.decode(data)["Setpoint"] == pytest.approx(-3000.0)
    codec.encode({**base, "Setpoint": 12.3})
    assert codec.clamped == 0


def test_refused_value_names_message_signal_and_limits() -> None:
    codec = _drive_cmd("fd", "ankle_r", Policy.REFUSE)
    base = {"E2E_CRC": 0, "E2E_Counter": 3, "Mode": 1, "Enable": 1}
    with pytest.raises(SignalRangeError, match=r"DriveCmd_ankle_r signal Setpoint: value 150.5 outside \[-150"):
        codec.encode({**base, "Setpoint": 150.5})
    with pytest.raises(SignalRangeError, match="Mode"):
        codec.encode({**base, "Setpoint": 1.0, "Mode": 9})


def test_nan_and_inf_refused_even_when_clamping() -> None:
    codec = _drive_cmd("classic", "torso", Policy.CLAMP)
    base = {"E2E_CRC": 0, "E2E_Counter": 3, "Mode": 1, "Enable": 1}
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(SignalRangeError, match="not finite"):
            codec.encode({**base, "Setpoint": bad})


def test_float_signal_beyond_float32_refused_not_inf() -> None:
    msg = load_vendor(VENDOR_FILES["odrive"]).get_message_by_name("Axis0_Set_Input_Torque")
    codec = Codec(msg)
    with pytest.raises(SignalRangeError, match="Input_Torque"):
        codec.encode({"Input_Torque": 1e39})
    clamp = Codec(msg, default_policy=Policy.CLAMP)
    assert math.isfinite(clamp.decode(clamp.encode({"Input_Torque": 1e39}))["Input_Torque"])


def test_decode_into_reports_bad_length_and_mux_without_raising() -> None:
    msg = DBS["mux"].get_message_by_name("Mux")
    codec = Codec(msg)
    out = [0.0] * len(codec.names)
    assert codec.decode_into(b"\x00" * 7, out) == DecodeStatus.BAD_LENGTH
    assert codec.decode_into(b"", out) == DecodeStatus.BAD_LENGTH
    assert codec.decode_into(b"\x0f" + b"\x00" * 7, out) == DecodeStatus.BAD_MUX  # page 15 undefined
    with pytest.raises(CodecError, match="Mux: payload of 7 bytes, DBC says 8"):
        codec.decode(b"\x00" * 7)


def test_multiplexed_pages_leave_other_page_untouched() -> None:
    msg = DBS["mux"].get_message_by_name("Mux")
    codec = Codec(msg)
    data = codec.encode({"Page": 1, "Head": 7, "Flt": 1.5, "BigU": 1001})
    assert data == msg.encode({"Page": 1, "Head": 7, "Flt": 1.5, "BigU": 1001})
    out = [-99.0] * len(codec.names)
    assert codec.decode_into(data, out) == DecodeStatus.OK
    assert out[codec.index["Flt"]] == 1.5 and out[codec.index["BigU"]] == 1001
    assert out[codec.index["BigS"]] == -99.0 and out[codec.index["Odd"]] == -99.0
    with pytest.raises(CodecError, match="missing value for signal BigU"):
        codec.encode({"Page": 1, "Head": 7, "Flt": 1.5})


def test_unknown_names_are_errors() -> None:
    msg = DBS["fd"].get_message_by_name("SYNC")
    with pytest.raises(CodecError, match="policy for unknown signal"):
        Codec(msg, policies={"Nope": Policy.CLAMP})
    with pytest.raises(CodecError, match=r"unknown signal\(s\) \['Nope'\]"):
        Codec(msg).encode({"E2E_CRC": 0, "Cycle": 1, "Nope": 2})
