"""The flight application: ``coaa-fly MISSION`` (see docs/flight.md).

The executor (:mod:`.executor`) is an explicit state machine talking to an
:class:`~coaa_offboard.app.autopilot.Autopilot`, a scan source and a clock; only the CLI
(:mod:`.cli`) builds the real ones (MAVSDK, Zenoh, ``time.monotonic``).
"""
