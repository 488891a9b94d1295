"""Plans: minimum time, timetable driving, the optimisation problem, CMA-ES, the reference, plans and figures."""
