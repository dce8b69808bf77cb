"""Robot bridge: robots on zenoh (frames and tasks in, plans and status out) to the orchestrator's HTTP API."""
