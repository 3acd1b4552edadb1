"""Search ground station: service, persistence, MAVLink link, CLI."""
