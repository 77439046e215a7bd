"""exo-rt: adaptive impedance control for lower-limb exoskeletons over CAN.

Layout (functional core, imperative shell):

- ``exo_rt.model``     Pinocchio model terms (M, h, B, W, Y0) with a preallocated workspace.
- ``exo_rt.control``   pure controllers: impedance generator, laws, LS adaptation, filters.
- ``exo_rt.sim``       offline simulator (controller + plant physics in one process).
- ``exo_rt.can``       DBC codec, E2E protection, buses, bus-load budget, logs.
- ``exo_rt.loop``      the real-time daemon: lifecycle, safety, scheduling.
- ``exo_rt.telemetry`` Zenoh publisher, subscriber, recorder.
"""

__version__ = "0.1.0"
