"""The autopilot's MAVLink side: link endpoints and the protocol state machines (sans-IO)."""
