"""Fast CAN message codec compiled once from a cantools ``Message``.

Every bit position, width, signedness, scale and offset comes from cantools' ``Signal`` objects;
nothing here knows a layout. At construction the message is turned into a small Python function
(integer shifts and masks on ``int.from_bytes``), which is 10x or more faster than
``Message.decode``/``encode`` and bit-exact with them (tests/test_can_codec*.py).

Hot path: ``decode_into(data, out)`` (never raises on bus input, returns a ``DecodeStatus``) and
``encode_seq(values)`` with the signal order fixed in ``Codec.names``. Dict API for tests and
start-up: ``decode(data)`` and ``encode(mapping)``.

Encoding never wraps: a value outside the signal's range is clamped (policy ``CLAMP``, reported in
``Codec.clamped``) or refused with ``SignalRangeError`` (policy ``REFUSE``, the default).
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Mapping, MutableSequence, Sequence
from dataclasses import dataclass
from typing import Any, Callable

from cantools.database.can import Message, Signal
from cantools.database.conversion import LinearIntegerConversion, NamedSignalConversion

__all__ = [
    "Codec", "CodecError", "DecodeStatus", "Policy", "RawField", "SignalRangeError", "SignalInfo",
]

_F32_MAX = 3.4028234663852886e38


class CodecError(ValueError):
    """A message cannot be compiled, or values cannot be encoded (names the message/signal)."""


class SignalRangeError(CodecError):
    """A value outside a REFUSE signal's range, or not finite."""


class DecodeStatus(enum.IntEnum):
    OK = 0
    BAD_LENGTH = 1  # payload length differs from the DBC length
    BAD_MUX = 2  # multiplexer value selects no page the DBC defines


class Policy(enum.Enum):
    REFUSE = "refuse"
    CLAMP = "clamp"


@dataclass(frozen=True)
class SignalInfo:
    """Compile-time facts of one signal, all taken from the cantools ``Signal``."""

    name: str
    index: int
    big_endian: bool
    shift: int  # LSB position in the little-endian (or big-endian) integer of the payload
    length: int
    signed: bool
    is_float: bool
    scale: float
    offset: float
    lo: float  # physical limits used by the encoder (DBC range within the representable range)
    hi: float
    policy: Policy
    mux_signal: str | None
    mux_ids: tuple[int, ...]


@dataclass(frozen=True)
class RawField:
    """Raw-bit access to one signal of a payload (used by E2E for counter and CRC)."""

    big_endian: bool
    shift: int
    length: int
    nbytes: int

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def byte_index(self) -> int | None:
        """Index of the byte if the field is exactly one whole byte, else None."""
        if self.length != 8 or self.shift % 8:
            return None
        k = self.shift // 8
        return self.nbytes - 1 - k if self.big_endian else k

    def get(self, data: bytes | bytearray) -> int:
        order = "big" if self.big_endian else "little"
        return (int.from_bytes(data, order) >> self.shift) & self.mask

    def set(self, data: bytearray, raw: int) -> None:
        order = "big" if self.big_endian else "little"
        x = int.from_bytes(data, order)
        x = (x & ~(self.mask << self.shift)) | ((raw & self.mask) << self.shift)
        data[:] = x.to_bytes(self.nbytes, order)


def _shift_of(sig: Signal, nbytes: int) -> int:
    """LSB position of ``sig`` in the payload read as one integer in the signal's byte order."""
    if sig.byte_order == "little_endian":
        return sig.start
    # Motorola: DBC start is the MSB in sawtooth numbering (byte = start // 8, bit = start % 8)
    msb = (nbytes - 1 - sig.start // 8) * 8 + sig.start % 8
    return msb - sig.length + 1


def _raw_limits(sig: Signal) -> tuple[float, float]:
    if sig.is_float:
        big = _F32_MAX if sig.length == 32 else 1.7976931348623157e308
        return -big, big
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def _physical_limits(sig: Signal, where: str) -> tuple[float, float]:
    rlo, rhi = _raw_limits(sig)
    if sig.is_float:
        lo, hi = rlo * sig.scale + sig.offset, rhi * sig.scale + sig.offset
    else:
        a, b = rlo * sig.scale + sig.offset, rhi * sig.scale + sig.offset
        lo, hi = min(a, b), max(a, b)
    # the DBC range narrows the representable one; [0|0] means "not given" (cantools: None)
    if sig.minimum is not None and sig.maximum is not None and sig.minimum == sig.maximum == 0:
        return lo, hi
    if sig.minimum is not None:
        lo = max(lo, sig.minimum)
    if sig.maximum is not None:
        hi = min(hi, sig.maximum)
    if lo > hi:
        raise CodecError(f"{where}: DBC range [{sig.minimum}|{sig.maximum}] lies outside what "
                         f"{sig.length} bits can carry")
    return lo, hi


def _conversion_kind(sig: Signal) -> str:
    conv: Any = sig.conversion
    if isinstance(conv, NamedSignalConversion):
        conv = conv._conversion  # the value table wraps the numeric conversion
    if isinstance(conv, LinearIntegerConversion):
        return "int"
    return "linear" if (conv.scale, conv.offset) != (1, 0) or isinstance(conv.scale, float) else "identity"


_STRUCT_CODES = {8: "Bb", 16: "Hh", 32: "Ii", 64: "Qq"}
_MIN_STRUCT_FIELDS = 3  # below this one struct call costs more than the shifts it saves


@dataclass(frozen=True)
class _StructPlan:
    """One ``struct.Struct`` over the whole payload reading the byte-aligned fields of one byte order."""

    struct: struct.Struct
    indices: tuple[int, ...]  # signal index of each struct item, in payload order


def _struct_code(s: SignalInfo) -> str | None:
    if s.shift % 8 or s.length not in _STRUCT_CODES:
        return None
    if s.is_float:
        return "f" if s.length == 32 else "d"
    return _STRUCT_CODES[s.length][s.signed]


def _struct_plan(signals: Sequence[SignalInfo], nbytes: int, big: bool) -> _StructPlan | None:
    """Struct for the aligned fields of byte order ``big``, or None if it would not pay off."""
    fields: list[tuple[int, int, str, int]] = []  # (first byte, size, code, signal index)
    taken = bytearray(nbytes)
    candidates = [s for s in signals if s.big_endian == big]
    for s in candidates:
        code = _struct_code(s)
        if code is None or s.mux_signal is not None:
            continue  # page signals overlap other pages: left to shift/mask
        size = s.length // 8
        first = nbytes - s.shift // 8 - size if big else s.shift // 8
        if any(taken[first:first + size]):
            continue
        taken[first:first + size] = b"\x01" * size
        fields.append((first, size, code, s.index))
    if not fields or (len(fields) < len(candidates) and len(fields) < _MIN_STRUCT_FIELDS):
        return None
    fields.sort()
    fmt, pos = [">" if big else "<"], 0
    for first, size, code, _ in fields:
        fmt.append(f"{first - pos}x{code}" if first > pos else code)
        pos = first + size
    if pos < nbytes:
        fmt.append(f"{nbytes - pos}x")
    return _StructPlan(struct.Struct("".join(fmt)), tuple(f[3] for f in fields))


class _Gen:
    """Accumulates generated source lines with indentation."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def add(self, depth: int, text: str) -> None:
        self.lines.append("    " * depth + text)


class Codec:
    """Encoder/decoder of one CAN message, compiled from its cantools ``Message``.

    ``policies`` maps signal names to ``Policy``; signals not named use ``default_policy``.
    """

    def __init__(self, message: Message, policies: Mapping[str, Policy | str] | None = None,
                 default_policy: Policy = Policy.REFUSE) -> None:
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.is_fd: bool = bool(message.is_fd)
        # a 29-bit frame with the same number is a different frame (CAN identifies by both)
        self.is_extended: bool = bool(message.is_extended_frame)
        self.is_multiplexed: bool = message.is_multiplexed()
        policies = dict(policies or {})
        unknown = set(policies) - {s.name for s in message.signals}
        if unknown:
            raise CodecError(f"message {self.name}: policy for unknown signal(s) {sorted(unknown)}")
        self.signals: tuple[SignalInfo, ...] = tuple(
            self._info(i, s, Policy(policies.get(s.name, default_policy))) for i, s in enumerate(message.signals))
        self.names: tuple[str, ...] = tuple(s.name for s in self.signals)
        self.index: dict[str, int] = {n: i for i, n in enumerate(self.names)}
        self.clamped: int = 0  # bit i set: signal i was clamped in the last encode
        self._check_mux()
        self._plans: dict[bool, _StructPlan] | None = None
        self._bias: dict[bool, int] | None = None
        self.source: dict[str, str] = {}  # generated functions, for review and debugging
        self._decode_into: Callable[[Any, MutableSequence[float]], int] = self._compile_decode()
        self._encode_seq: Callable[[Sequence[float]], bytes] = self._compile_encode()
        # the generated functions shadow the documented methods: no wrapper call on the hot path
        self.decode_into = self._decode_into  # type: ignore[method-assign]
        self.encode_seq = self._encode_seq  # type: ignore[method-assign]

    # ---- compile ---------------------------------------------------------------------------
    def _info(self, i: int, s: Signal, policy: Policy) -> SignalInfo:
        where = f"message {self.name} signal {s.name}"
        if s.is_float and s.length not in (32, 64):
            raise CodecError(f"{where}: float signal of {s.length} bits (only 32 or 64)")
        shift = _shift_of(s, self.length)
        if shift < 0 or shift + s.length > 8 * self.length:
            raise CodecError(f"{where}: bits {shift}..{shift + s.length - 1} outside {self.length} bytes")
        lo, hi = _physical_limits(s, where)
        return SignalInfo(s.name, i, s.byte_order == "big_endian", shift, s.length, bool(s.is_signed),
                          bool(s.is_float), s.scale, s.offset, lo, hi, policy, s.multiplexer_signal,
                          tuple(s.multiplexer_ids or ()))

    def _check_mux(self) -> None:
        by_name = {s.name: s for s in self.signals}
        for s in self.signals:
            if s.mux_signal is not None and by_name[s.mux_signal].mux_signal is not None:
                raise CodecError(f"message {self.name}: nested multiplexing ({s.mux_signal}) is not supported")

    def _ordered(self) -> list[SignalInfo]:
        # multiplexer signals must be read before the signals they select
        return sorted(self.signals, key=lambda s: s.mux_signal is not None)

    def _is_mux(self, s: SignalInfo) -> bool:
        return any(t.mux_signal == s.name for t in self.signals)

    def _env(self) -> dict[str, Any]:
        env: dict[str, Any] = {
            "_fb": int.from_bytes, "_round": round,
            "_f32": struct.Struct("<f"), "_u32": struct.Struct("<I"),
            "_f64": struct.Struct("<d"), "_u64": struct.Struct("<Q"), "_codec": self,
            "_scale": [s.scale for s in self.signals], "_offset": [s.offset for s in self.signals],
        }
        for big, plan in self._struct_plans().items():
            env["_sbe" if big else "_sle"] = plan.struct
        return env

    # A field struct can read whole: byte-aligned 8/16/32/64-bit integer or IEEE float, not on a
    # multiplexer page (pages overlap). struct then does extraction and sign extension in C.
    def _struct_plans(self) -> dict[bool, _StructPlan]:
        if self._plans is None:
            self._plans = {}
            for big in (False, True):
                plan = _struct_plan(self.signals, self.length, big)
                if plan is not None:
                    self._plans[big] = plan
        return self._plans

    def _in_struct(self, s: SignalInfo) -> bool:
        plan = self._struct_plans().get(s.big_endian)
        return plan is not None and s.index in plan.indices

    def _biased(self) -> dict[bool, int]:
        """Per byte order: XOR mask of the sign bits of signed integer fields read by shift/mask.

        XOR-ing the payload integer once with it lets each signed field decode as ``u - 2**(n-1)``
        (one op instead of two). Only fields no other signal overlaps qualify: the flipped bit
        would otherwise corrupt the overlapping signal.
        """
        if self._bias is None:
            self._bias = {False: 0, True: 0}
            for s in self.signals:
                if s.signed and not s.is_float and not self._in_struct(s) and not self._overlaps(s):
                    self._bias[s.big_endian] |= 1 << (s.shift + s.length - 1)
        return self._bias

    def _overlaps(self, s: SignalInfo) -> bool:
        return any(t is not s and t.big_endian == s.big_endian and t.shift < s.shift + s.length
                   and s.shift < t.shift + t.length for t in self.signals)

    def _raw_expr(self, s: SignalInfo) -> str:
        """Python expression of the raw value of ``s`` from ``x`` (little) / ``y`` (big endian)."""
        if self._in_struct(s):
            return f"f{s.index}"
        src = "y" if s.big_endian else "x"
        e = src if s.shift == 0 else f"{src} >> {s.shift}"
        if s.shift + s.length < 8 * self.length:  # the top field needs no mask
            e = f"{e} & {(1 << s.length) - 1}"
        if s.is_float:
            f, u = ("_f32", "_u32") if s.length == 32 else ("_f64", "_u64")
            return f"{f}.unpack({u}.pack({e}))[0]"
        if s.signed:
            sb = 1 << (s.length - 1)
            if self._biased()[s.big_endian] >> (s.shift + s.length - 1) & 1:
                return f"(({e}) - {sb})"
            return f"((({e}) ^ {sb}) - {sb})"
        return f"({e})"

    def _needs_int(self, big: bool) -> bool:
        return any(s.big_endian == big and not self._in_struct(s) for s in self.signals)

    def _compile_decode(self) -> Callable[[Any, MutableSequence[float]], int]:
        g = _Gen()
        g.add(0, "def decode_into(data, out):")
        g.add(1, f"if len(data) != {self.length}:")
        g.add(2, "return _BAD_LENGTH")
        for big, plan in self._struct_plans().items():
            g.add(1, f"{', '.join(f'f{i}' for i in plan.indices)}, = {'_sbe' if big else '_sle'}.unpack(data)")
        for big, var in ((False, "x"), (True, "y")):
            if self._needs_int(big):
                bias = self._biased()[big]
                g.add(1, f"{var} = _fb(data, {'big' if big else 'little'!r})" + (f" ^ {bias}" if bias else ""))
        mux_vals: dict[str, str] = {}
        for s in self._ordered():
            depth = 1
            if s.mux_signal is not None:
                g.add(1, f"if {mux_vals[s.mux_signal]} in {s.mux_ids!r}:")
                depth = 2
            raw = self._raw_expr(s)
            if self._is_mux(s):
                var = f"m{s.index}"
                mux_vals[s.name] = var
                g.add(depth, f"{var} = {raw}")
                raw = var
            g.add(depth, f"out[{s.index}] = {self._scaled_expr(s, raw)}")
        for name, var in mux_vals.items():
            ids = sorted({i for t in self.signals if t.mux_signal == name for i in t.mux_ids})
            g.add(1, f"if {var} not in {tuple(ids)!r}:")
            g.add(2, "return _BAD_MUX")
        g.add(1, "return _OK")
        return self._exec(g, "decode_into")

    def _exec(self, g: _Gen, name: str) -> Any:
        env = self._env()
        # the enum members themselves, so callers may compare with ``is`` as well as ``==``
        env.update(_OK=DecodeStatus.OK, _BAD_LENGTH=DecodeStatus.BAD_LENGTH, _BAD_MUX=DecodeStatus.BAD_MUX)
        self.source[name] = "\n".join(g.lines)
        exec(self.source[name], env)  # noqa: S102 - source generated above from the DBC only
        return env[name]

    def _scaled_expr(self, s: SignalInfo, raw: str) -> str:
        """raw -> physical exactly as cantools computes it (raw * scale + offset), constants inlined."""
        kind = _conversion_kind(self.message.signals[s.index])
        if kind == "identity":
            return raw
        expr = f"{raw} * {s.scale!r}"
        # adding an int 0 or 0.0 never changes a float result except -0.0, which compares equal
        return expr if s.offset == 0 else f"{expr} + {s.offset!r}"

    def _raw_needs_saturation(self, s: SignalInfo) -> bool:
        """False if rounding the physical limits already lands inside the raw range.

        Every conversion below ((a - offset) / scale, divmod, round) is monotonic in ``a``, so the
        raw values of [lo, hi] lie between those of the two ends; only then is saturation dropped.
        """
        if s.is_float:
            return True
        rlo, rhi = _raw_limits(self.message.signals[s.index])
        ends = (self._raw_of(s, s.lo), self._raw_of(s, s.hi))
        return not (rlo <= min(ends) and max(ends) <= rhi)

    def _raw_of(self, s: SignalInfo, a: float) -> int:
        """The generated encoder's arithmetic, evaluated at compile time (for the range ends)."""
        kind = _conversion_kind(self.message.signals[s.index])
        if kind == "identity":
            return round(a)
        if kind == "int":
            q, rem = divmod(a - s.offset, s.scale)
            return round(q if rem == 0 else (a - s.offset) / s.scale)
        return round((a - s.offset) / s.scale)

    def _encode_value(self, g: _Gen, depth: int, s: SignalInfo, var: str) -> None:
        """Lines computing raw ``var`` of ``s`` from ``v[index]``: range policy, then cantools' arithmetic."""
        i = s.index
        g.add(depth, f"a = v[{i}]")
        g.add(depth, f"if not ({s.lo!r} <= a <= {s.hi!r}):")
        g.add(depth + 1, f"a = _codec._out_of_range({i}, a)")
        g.add(depth + 1, f"c |= {1 << i}")
        kind = _conversion_kind(self.message.signals[i])
        if s.is_float:
            expr = "a" if kind == "identity" else f"(a - _offset[{i}]) / _scale[{i}]"
            if self._in_struct(s):
                g.add(depth, f"{var} = {expr}")  # struct packs the float itself
            else:
                f, u = ("_f32", "_u32") if s.length == 32 else ("_f64", "_u64")
                g.add(depth, f"{var} = {u}.unpack({f}.pack({expr}))[0]")
            return
        if kind == "identity":
            g.add(depth, f"{var} = _round(a)")
        elif kind == "int":
            # same arithmetic as cantools' LinearIntegerConversion (exact when divisible)
            g.add(depth, f"q, rem = divmod(a - {s.offset!r}, {s.scale!r})")
            g.add(depth, f"{var} = _round(q if rem == 0 else (a - {s.offset!r}) / {s.scale!r})")
        elif s.offset == 0:
            g.add(depth, f"{var} = _round(a / {s.scale!r})")  # (a - 0) / s == a / s exactly
        else:
            g.add(depth, f"{var} = _round((a - {s.offset!r}) / {s.scale!r})")
        if self._raw_needs_saturation(s):
            rlo, rhi = _raw_limits(self.message.signals[i])
            # rounding at the very edge of the range may step one LSB outside: saturate, never wrap
            g.add(depth, f"if {var} < {int(rlo)}: {var} = {int(rlo)}")
            g.add(depth, f"elif {var} > {int(rhi)}: {var} = {int(rhi)}")

    def _compile_encode(self) -> Callable[[Sequence[float]], bytes]:
        g = _Gen()
        g.add(0, "def encode_seq(v):")
        g.add(1, "c = 0")
        plans = self._struct_plans()
        only_struct = len(plans) == 1 and not self._needs_int(False) and not self._needs_int(True)
        if not self.is_multiplexed and (only_struct or not plans):
            self._encode_flat(g, only_struct)
        else:
            self._encode_general(g)
        return self._exec(g, "encode_seq")

    def _encode_flat(self, g: _Gen, only_struct: bool) -> None:
        """No multiplexing: every raw value into a local, then one struct pack or one integer."""
        for s in self.signals:
            self._encode_value(g, 1, s, f"r{s.index}")
        g.add(1, "_codec.clamped = c")
        if only_struct:
            big, plan = next(iter(self._struct_plans().items()))
            g.add(1, f"return {'_sbe' if big else '_sle'}.pack({', '.join(f'r{i}' for i in plan.indices)})")
            return
        for big, var in ((False, "x"), (True, "y")):
            terms = []
            for s in self.signals:
                if s.big_endian != big:
                    continue
                r = f"r{s.index}"
                if s.signed and not s.is_float:
                    # biased to 0..2**n-1, so no mask; the final XOR turns it into two's complement
                    r = f"({r} + {1 << (s.length - 1)})"
                terms.append(r if s.shift == 0 else f"{r} << {s.shift}")
            if terms:
                bias = sum(1 << (s.shift + s.length - 1) for s in self.signals
                           if s.big_endian == big and s.signed and not s.is_float)
                body = " | ".join(terms)
                g.add(1, f"{var} = " + (f"({body}) ^ {bias}" if bias else body))
        n = self.length
        if self._needs_int(True) and self._needs_int(False):
            g.add(1, f"return (x | _fb(y.to_bytes({n}, 'big'), 'little')).to_bytes({n}, 'little')")
        elif self._needs_int(True):
            g.add(1, f"return y.to_bytes({n}, 'big')")
        elif self._needs_int(False):
            g.add(1, f"return x.to_bytes({n}, 'little')")
        else:
            g.add(1, f"return {bytes(n)!r}")  # a message without signals

    def _encode_general(self, g: _Gen) -> None:
        """Multiplexed (or struct and shift/mask mixed): masked OR per signal, pages conditional."""
        g.add(1, "x = 0")
        g.add(1, "y = 0")
        mux_vals: dict[str, str] = {}
        for s in self._ordered():
            depth = 1
            if s.mux_signal is not None:
                g.add(1, f"if {mux_vals[s.mux_signal]} in {s.mux_ids!r}:")
                depth = 2
            var = f"r{s.index}"
            self._encode_value(g, depth, s, var)
            if s.is_float and self._in_struct(s):
                f, u = ("_f32", "_u32") if s.length == 32 else ("_f64", "_u64")
                g.add(depth, f"{var} = {u}.unpack({f}.pack({var}))[0]")
            if self._is_mux(s):
                mux_vals[s.name] = var
            dst = "y" if s.big_endian else "x"
            g.add(depth, f"{dst} |= ({var} & {(1 << s.length) - 1}) << {s.shift}")
        for name, var in mux_vals.items():
            ids = sorted({i for t in self.signals if t.mux_signal == name for i in t.mux_ids})
            g.add(1, f"if {var} not in {tuple(ids)!r}:")
            g.add(2, f"_codec._bad_mux({self.index[name]}, {var})")
        n = self.length
        if any(s.big_endian for s in self.signals):
            g.add(1, f"x |= _fb(y.to_bytes({n}, 'big'), 'little')")
        g.add(1, "_codec.clamped = c")
        g.add(1, f"return x.to_bytes({n}, 'little')")

    def _out_of_range(self, i: int, value: Any) -> float:
        s = self.signals[i]
        where = f"message {self.name} signal {s.name}"
        if not isinstance(value, (int, float)):
            raise SignalRangeError(f"{where}: value {value!r} is not a number")
        if isinstance(value, float):
            value = float(value)  # a numpy float64 reads as a plain number in the message
        if not math.isfinite(value):
            raise SignalRangeError(f"{where}: value {value!r} is not finite")
        if s.policy is Policy.REFUSE:
            raise SignalRangeError(f"{where}: value {value!r} outside [{s.lo!r}, {s.hi!r}] (refused)")
        return s.lo if value < s.lo else s.hi

    def _bad_mux(self, i: int, raw: int) -> None:
        raise CodecError(f"message {self.name}: multiplexer {self.names[i]} = {raw} selects no page")

    # ---- hot path ----------------------------------------------------------------------------
    def decode_into(self, data: bytes | bytearray | memoryview, out: MutableSequence[float]) -> int:
        """Decode into ``out[i]`` for signal ``names[i]``; never raises on malformed payloads.

        Returns a ``DecodeStatus`` value (a plain int on the hot path: 0 = OK). Signals of
        multiplexer pages other than the one received are left untouched.
        """
        return self._decode_into(data, out)

    def encode_seq(self, values: Sequence[float]) -> bytes:
        """Encode ``values[i]`` for signal ``names[i]``; sets ``clamped`` (bit i = signal i)."""
        return self._encode_seq(values)

    # ---- dict API (tests, start-up, tools) ---------------------------------------------------
    def decode(self, data: bytes | bytearray | memoryview) -> dict[str, float]:
        """Decode to {signal: value} (only the received multiplexer page); raises ``CodecError``."""
        out: list[Any] = [None] * len(self.names)
        status = self._decode_into(data, out)
        if status == DecodeStatus.BAD_LENGTH:
            raise CodecError(f"message {self.name}: payload of {len(data)} bytes, DBC says {self.length}")
        if status == DecodeStatus.BAD_MUX:
            raise CodecError(f"message {self.name}: multiplexer value selects no page")
        return {n: v for n, v in zip(self.names, out) if v is not None}

    def encode(self, values: Mapping[str, float]) -> bytes:
        """Encode {signal: value}; a multiplexed message needs only its selected page's signals."""
        unknown = set(values) - set(self.index)
        if unknown:
            raise CodecError(f"message {self.name}: unknown signal(s) {sorted(unknown)}")
        seq: list[float] = [0.0] * len(self.names)
        for s in self.signals:
            if s.name in values:
                seq[s.index] = values[s.name]
            elif s.mux_signal is None or values.get(s.mux_signal) in s.mux_ids:
                raise CodecError(f"message {self.name}: missing value for signal {s.name}")
            else:
                seq[s.index] = min(max(0.0, s.lo), s.hi)  # not on the selected page: never encoded
        return self.encode_seq(seq)

    def clamped_names(self) -> tuple[str, ...]:
        """Names of the signals clamped by the last encode."""
        return tuple(n for i, n in enumerate(self.names) if self.clamped >> i & 1)

    def raw_field(self, name: str) -> RawField:
        try:
            s = self.signals[self.index[name]]
        except KeyError:
            raise CodecError(f"message {self.name}: no signal {name!r}") from None
        return RawField(s.big_endian, s.shift, s.length, self.length)
