"""atp_client: the thin client for the atp planning service. Imports no torch."""
