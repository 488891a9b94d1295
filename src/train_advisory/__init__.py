"""Energy-optimal driver advisory system for trains."""
