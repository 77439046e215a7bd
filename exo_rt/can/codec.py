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
        return {
            "_fb": int.from_bytes, "_round": round, "_divmod": divmod, "_isfinite": math.isfinite,
            "_f32": struct.Struct("<f"), "_u32": struct.Struct("<I"),
            "_f64": struct.Struct("<d"), "_u64": struct.Struct("<Q"), "_codec": self,
            "_lf32": struct.Struct("<f").unpack_from, "_bf32": struct.Struct(">f").unpack_from,
            "_lf64": struct.Struct("<d").unpack_from, "_bf64": struct.Struct(">d").unpack_from,
            "_scale": [s.scale for s in self.signals], "_offset": [s.offset for s in self.signals],
        }

    def _compile_decode(self) -> Callable[[Any, MutableSequence[float]], int]:
        g = _Gen()
        g.add(0, "def decode_into(data, out):")
        g.add(1, f"if len(data) != {self.length}:")
        g.add(2, "return 1")
        if any(not s.big_endian and not (s.is_float and s.shift % 8 == 0) for s in self.signals):
            g.add(1, "x = _fb(data, 'little')")
        if any(s.big_endian and not (s.is_float and s.shift % 8 == 0) for s in self.signals):
            g.add(1, "y = _fb(data, 'big')")
        mux_vals: dict[str, str] = {}
        for s in self._ordered():
            depth = 1
            if s.mux_signal is not None:
                ids = s.mux_ids
                g.add(1, f"if {mux_vals[s.mux_signal]} in {ids!r}:")
                depth = 2
            src = "y" if s.big_endian else "x"
            if s.is_float and s.shift % 8 == 0:
                # byte-aligned IEEE value (ODrive): one struct call straight from the payload
                k = s.shift // 8
                byte = self.length - k - s.length // 8 if s.big_endian else k
                fn = ("_bf" if s.big_endian else "_lf") + str(s.length)
                g.add(depth, f"r = {fn}(data, {byte})[0]")
            else:
                g.add(depth, f"r = ({src} >> {s.shift}) & {(1 << s.length) - 1}")
            if s.is_float and s.shift % 8:
                f, u = ("_f32", "_u32") if s.length == 32 else ("_f64", "_u64")
                g.add(depth, f"r = {f}.unpack({u}.pack(r))[0]")
            elif s.is_float:
                pass
            elif s.signed:
                sb = 1 << (s.length - 1)
                g.add(depth, f"r = (r ^ {sb}) - {sb}")
            if self._is_mux(s):
                var = f"m{s.index}"
                mux_vals[s.name] = var
                g.add(depth, f"{var} = r")
            g.add(depth, f"out[{s.index}] = {self._scaled_expr(s)}")
        for name, var in mux_vals.items():
            ids = sorted({i for t in self.signals if t.mux_signal == name for i in t.mux_ids})
            g.add(1, f"if {var} not in {tuple(ids)!r}:")
            g.add(2, "return 2")
        g.add(1, "return 0")
        env = self._env()
        exec("\n".join(g.lines), env)  # noqa: S102 - source generated above from the DBC only
        return env["decode_into"]

    def _scaled_expr(self, s: SignalInfo) -> str:
        """raw -> physical exactly as cantools computes it (raw * scale + offset), constants inlined."""
        kind = _conversion_kind(self.message.signals[s.index])
        if kind == "identity":
            return "r"
        expr = f"r * {s.scale!r}"
        # adding an int 0 or 0.0 never changes a float result except -0.0, which compares equal
        return expr if s.offset == 0 else f"{expr} + {s.offset!r}"

    def _compile_encode(self) -> Callable[[Sequence[float]], bytes]:
        g = _Gen()
        g.add(0, "def encode_seq(v):")
        g.add(1, "x = 0")
        g.add(1, "y = 0")
        g.add(1, "c = 0")
        mux_vals: dict[str, str] = {}
        for s in self._ordered():
            depth = 1
            if s.mux_signal is not None:
                g.add(1, f"if {mux_vals[s.mux_signal]} in {s.mux_ids!r}:")
                depth = 2
            i = s.index
            g.add(depth, f"a = v[{i}]")
            g.add(depth, f"if not ({s.lo!r} <= a <= {s.hi!r}):")
            g.add(depth + 1, f"a = _codec._out_of_range({i}, a)")
            g.add(depth + 1, f"c |= {1 << i}")
            kind = _conversion_kind(self.message.signals[i])
            if s.is_float:
                f, u = ("_f32", "_u32") if s.length == 32 else ("_f64", "_u64")
                expr = "a" if kind == "identity" else f"(a - _offset[{i}]) / _scale[{i}]"
                g.add(depth, f"r = {u}.unpack({f}.pack({expr}))[0]")
            else:
                if kind == "identity":
                    g.add(depth, "r = _round(a)")
                elif kind == "int":
                    # same arithmetic as cantools' LinearIntegerConversion (exact when divisible)
                    g.add(depth, f"q, rem = _divmod(a - {s.offset!r}, {s.scale!r})")
                    g.add(depth, f"r = _round(q if rem == 0 else (a - {s.offset!r}) / {s.scale!r})")
                elif s.offset == 0:
                    g.add(depth, f"r = _round(a / {s.scale!r})")  # (a - 0) / s == a / s exactly
                else:
                    g.add(depth, f"r = _round((a - {s.offset!r}) / {s.scale!r})")
                rlo, rhi = _raw_limits(self.message.signals[i])
                # rounding at the very edge of the range may step one LSB outside: saturate, never wrap
                g.add(depth, f"if r < {int(rlo)}: r = {int(rlo)}")
                g.add(depth, f"elif r > {int(rhi)}: r = {int(rhi)}")
            if self._is_mux(s):
                var = f"m{i}"
                mux_vals[s.name] = var
                g.add(depth, f"{var} = r")
            dst = "y" if s.big_endian else "x"
            g.add(depth, f"{dst} |= (r & {(1 << s.length) - 1}) << {s.shift}")
        for name, var in mux_vals.items():
            ids = sorted({i for t in self.signals if t.mux_signal == name for i in t.mux_ids})
            g.add(1, f"if {var} not in {tuple(ids)!r}:")
            g.add(2, f"_codec._bad_mux({self.index[name]}, {var})")
        n = self.length
        if any(s.big_endian for s in self.signals):
            g.add(1, f"x |= _fb(y.to_bytes({n}, 'big'), 'little')")
        g.add(1, "_codec.clamped = c")
        g.add(1, f"return x.to_bytes({n}, 'little')")
        env = self._env()
        exec("\n".join(g.lines), env)  # noqa: S102 - source generated above from the DBC only
        return env["encode_seq"]

    def _out_of_range(self, i: int, value: Any) -> float:
        s = self.signals[i]
        where = f"message {self.name} signal {s.name}"
        if not isinstance(value, (int, float)):
            raise SignalRangeError(f"{where}: value {value!r} is not a number")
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
