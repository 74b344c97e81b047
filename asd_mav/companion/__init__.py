"""The companion: flight sequence, loop, holds and faults over a MAVLink link (see README.md)."""
