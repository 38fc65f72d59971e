"""The wire: MAVLink dialect, codec, Zenoh bus, key expressions, frame conversions."""
