"""`exo-telemetry watch`: a plain-text live dashboard of one device.

Plain text (ANSI clear only on a terminal) so it works over ssh, in logs and in tests without
an extra dependency. Rendering is a pure function of a `WatchModel`, fed by the subscriber.
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
import time
from typing import Any

import numpy as np

from .schema import BINARY_KEYS
from .subscriber import Message, TelemetrySubscriber, alive_devices, query_info
from .zenoh_config import ZenohSettings

PARAM_NAMES = ("m_l", "j_l", "h_g·m_l", "h_g²·m_l")
ONCE_NEEDS = ("state", "timing", "health", "adapt")


class WatchModel:
    """Latest record per key, receive counts and sequence gaps (lost samples)."""

    def __init__(self) -> None:
        self.latest: dict[str, np.void] = {}
        self.received = collections.Counter()
        self.lost = collections.Counter()
        self._last_seq: dict[str, int] = {}
        self.events: collections.deque = collections.deque(maxlen=6)
        self.info: dict[str, Any] = {}
        self.device = "?"
        self.alive = False

    def decimation(self, key: str) -> int:
        rates, hz = self.info.get("rates_hz", {}), self.info.get("cycle_hz")
        if key in rates and hz and rates[key] > 0:
            return max(1, round(hz / rates[key]))
        return 1

    def update(self, msg: Message) -> None:
        self.device = msg.device
        if msg.event is not None:
            self.events.append(msg.event)
            self._count(msg.key, int(msg.event.get("seq", 0)), 1)
            return
        recs = msg.records
        if recs is None or len(recs) == 0:
            return
        self._count(msg.key, int(recs[0]["seq"]), self.decimation(msg.key))
        self.received[msg.key] += len(recs) - 1
        self._last_seq[msg.key] = int(recs[-1]["seq"])
        self.latest[msg.key] = recs[-1].copy()

    def _count(self, key: str, seq: int, step: int) -> None:
        last = self._last_seq.get(key)
        if last is not None and seq > last + step:
            self.lost[key] += (seq - last) // step - 1
        self._last_seq[key] = seq
        self.received[key] += 1


def _f(x: float, scale: float = 1.0, width: int = 8, prec: int = 2) -> str:
    return f"{'—':>{width}}" if not math.isfinite(float(x)) else f"{float(x) * scale:{width}.{prec}f}"


def render(m: WatchModel) -> str:
    lines = []
    lay = m.info.get("layout", {})
    h = m.latest.get("health")
    state = h["state"].rstrip(b"\0").decode(errors="replace") if h is not None else "?"
    faults = int(h["faults"]) if h is not None else 0
    lines.append(f"exo-rt telemetry | device {m.device} | alive {'yes' if m.alive else 'no'} | "
                 f"lifecycle {state} | faults {faults}")
    st = m.latest.get("state")
    if st is not None:
        n = st["q"].shape[0]
        joints = lay.get("joint_names") or [f"j{i}" for i in range(n)]
        links = lay.get("link_names") or [f"l{i}" for i in range(st['f'].shape[0])]
        lines.append(f"cycle {int(st['seq'])}  t {float(st['t']):.3f} s")
        lines.append(f"{'joint':<8}{'q°':>8}{'q_d°':>8}{'e°':>8}{'q0°':>8}{'q̇°/s':>9}"
                     f"{'u_des':>9}{'u_app':>9}  {'link':<8}{'f Nm':>8}")
        for j in range(n):
            link = f"{links[j]:<8}{_f(st['f'][j])}" if j < len(links) else ""
            lines.append(
                f"{joints[j]:<8}{_f(st['q'][j], 180 / math.pi)}{_f(st['q_d'][j], 180 / math.pi)}"
                f"{_f(st['e'][j], 180 / math.pi)}{_f(st['q0'][j], 180 / math.pi)}"
                f"{_f(st['v'][j], 180 / math.pi, 9, 1)}{_f(st['u_desired'][j], 1, 9, 1)}"
                f"{_f(st['u_applied'][j], 1, 9, 1)}  {link}"
            )
    else:
        lines.append("(no state yet)")
    tm = m.latest.get("timing")
    if tm is not None:
        lines.append(f"loop: period {float(tm['period']) * 1e3:.3f} ms  jitter "
                     f"{float(tm['jitter']) * 1e6:.1f} us  compute {float(tm['compute']) * 1e6:.1f} us"
                     f"  overruns {int(tm['overruns'])}")
    ad = m.latest.get("adapt")
    if ad is not None:
        parts = []
        for i, p in enumerate(ad["p_hat"]):
            name = PARAM_NAMES[i] if i < len(PARAM_NAMES) else f"p{i}"
            truth = float(ad["p_true"][i])
            tail = f"/{truth:.3g} ({(p - truth) / truth * 100:+.1f}%)" if math.isfinite(truth) \
                and truth != 0 else ""
            parts.append(f"{name} {float(p):.3g}{tail}")
        lines.append("p̂ (est/true): " + "  ".join(parts))
    bus = m.latest.get("bus")
    if bus is not None:
        lines.append("bus: " + "  ".join(
            f"#{b} load {float(bus['load'][b]) * 100:.0f}% rx {int(bus['frames_rx'][b])} "
            f"tx {int(bus['frames_tx'][b])} e2e {int(bus['e2e_errors'][b])} "
            f"errframes {int(bus['error_frames'][b])}" for b in range(bus["load"].shape[0])))
    recv = "  ".join(f"{k} {m.received[k]}/lost {m.lost[k]}" for k in (*BINARY_KEYS, "events"))
    lines.append(f"received: {recv}")
    if h is not None:
        drops = "  ".join(f"{k} {int(d)}" for k, d in zip(BINARY_KEYS, h["dropped"]))
        lines.append(f"daemon dropped: {drops}  events overflow {int(h['events_overflow'])}")
    for ev in list(m.events):
        extra = {k: v for k, v in ev.items() if k not in ("v", "seq", "t", "kind")}
        lines.append(f"event #{ev.get('seq')} t={ev.get('t')}: {ev.get('kind')} {extra}")
    return "\n".join(lines)


def run_watch(args: argparse.Namespace, settings: ZenohSettings, stop: Any) -> int:
    model = WatchModel()
    seconds = args.seconds if args.seconds else (10.0 if args.once else None)
    deadline = time.monotonic() + seconds if seconds else None
    tty = sys.stdout.isatty()
    with TelemetrySubscriber(settings, args.device, callback=model.update) as sub:
        infos = query_info(sub.session, args.device, timeout=1.0)
        if infos:
            model.info = infos[0]
        model.alive = bool(alive_devices(sub.session, timeout=0.5))
        next_frame = time.monotonic()
        while not stop and (deadline is None or time.monotonic() < deadline):
            time.sleep(0.05)
            if args.once:
                if all(model.received[k] for k in ONCE_NEEDS):
                    break
                continue
            if time.monotonic() >= next_frame:
                next_frame += args.refresh
                sys.stdout.write(("\x1b[H\x1b[2J" if tty else "\n") + render(model) + "\n")
                sys.stdout.flush()
        if args.once:
            sys.stdout.write(render(model) + "\n")
            sys.stdout.flush()
    return 0 if model.received["state"] else 1
