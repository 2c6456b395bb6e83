"""The electrical microgrid: averaged inverter dq model, test systems, events, plant server."""
