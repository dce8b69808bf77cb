"""What every PACA service shares: settings base, inference engine, errors, metrics, health."""
