"""``exo-rt bench``: the plant emulator, the daemon and a telemetry monitor as separate processes on
the built-in bench bus, the controller enabled from the CAN panel, one scenario walked, and a
report (report.json, figures, CAN logs, telemetry MCAP, the emulator's truth) comparing the run with
the offline simulator. Modules: ``transport`` (vcan0 or udp_multicast in a private namespace),
``configs`` (the daemon and emulator configs for that transport), ``monitor`` (the telemetry
subscriber process), ``orchestrate`` (start, arm, walk, stop), ``report`` (numbers from the files).
"""
