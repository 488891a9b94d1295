"""The physical model, without numerics: line, train, wind, forces, energy, per-car track tables, journeys."""
