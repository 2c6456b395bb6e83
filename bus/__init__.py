"""The wire: key expressions, message types, Zenoh session config and link impairments."""
