"""atp_service: the long-running Zenoh planning service (atp-service)."""
