"""The bench's operator panel: one process that sends the Panel frame every 10 ms (its heartbeat)
and presses a button when the bench appends its name to a command file.

    python -m exo_rt.bench.panel --config DAEMON.toml --commands FILE

One long-lived panel instead of ``exo-rt ctl reset`` then ``exo-rt ctl enable`` as new processes:
starting ctl takes one to two seconds on the loaded 2 cores, and the drives' watchdog (20 ms)
re-latched during that gap in the bench's first runs, so the enable came too late again and
again. Same encoder as ctl (``exo_rt.loop.operator.PanelEncoder``); a press is 3 frames with the
button held, then released (the daemon acts on the edge).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

PRESS_FRAMES = 3
NAMES = ("enable", "disable", "reset", "estop")


def run(config: Path, commands: Path) -> int:
    from exo_rt.can.bus import open_bus
    from exo_rt.loop.cli_ctl import CtlError, panel_target
    from exo_rt.loop.operator import Button, PanelEncoder
    from exo_rt.can.dbcload import load_dbc

    try:
        bus, dbc_path = panel_target(config)
    except CtlError as exc:
        print(f"panel: {exc}", file=sys.stderr)
        return 2
    enc = PanelEncoder.from_db(load_dbc(dbc_path))
    period = (enc.message.cycle_time or 10) / 1000.0
    stop = {"now": False}

    def on_signal(*_: Any) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    queue: list[bytes] = []
    sent = 0
    if bus.interface == "exo_mcast":
        # it hears nothing it needs: no receive socket, so no sender's datagrams are copied to it
        bus = replace(bus, options={**bus.options, "receive": False})
    pending = ""
    with open_bus(bus) as port, open(commands, "a+") as cmd_file:
        cmd_file.seek(0)
        if bus.interface != "exo_mcast":
            port.accept_only([enc.frame_id])  # keep the bus traffic in the kernel
        print("READY", flush=True)
        due = time.monotonic()
        while not stop["now"]:
            # the file stays open: one read a period sees what the bench appended
            pending += cmd_file.read()
            words, _, pending = pending.rpartition("\n")
            for word in words.split():
                if word in NAMES:
                    queue.extend(enc.press(Button[word.upper()], PRESS_FRAMES))
                    print(f"press {word}", flush=True)
            payload = queue.pop(0) if queue else enc.payload()
            sent += port.send(enc.message_for(payload))
            due += period
            time.sleep(max(0.0, due - time.monotonic()))
    print(f"DONE {{\"frames\": {sent}}}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m exo_rt.bench.panel")
    ap.add_argument("--config", required=True, type=Path)
    ap.add_argument("--commands", required=True, type=Path)
    a = ap.parse_args(argv)
    return run(a.config, a.commands)


if __name__ == "__main__":
    sys.exit(main())
