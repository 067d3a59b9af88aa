"""Eclipse Zenoh data plane: scans in, telemetry out (see docs/zenoh.md)."""
