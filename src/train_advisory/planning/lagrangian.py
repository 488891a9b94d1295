"""pycma's augmented Lagrangian, as both searches use it (the free command, :mod:`optimizer`, and
the phase switching points, :mod:`phases`): ``cma.ConstrainedFitnessAL`` without its file
loggers and archives; ``update(es)`` is called every iteration."""

from __future__ import annotations

import warnings

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # cma warns that matplotlib is missing; plots are ours
    import cma


class _QuietAugmentedLagrangian(cma.constraints_handler.AugmentedLagrangian):
    """pycma's augmented Lagrangian without its file loggers (they write ``outcmaes/`` into the
    working directory of whoever runs the optimiser)."""

    def _init_(self):
        self.logging = 0
        super()._init_()


class _ConstrainedFitnessAL(cma.ConstrainedFitnessAL):
    """``cma.ConstrainedFitnessAL`` with the quiet augmented Lagrangian above."""

    @property
    def al(self):
        if not self._al and self.dimension:
            self._al = _QuietAugmentedLagrangian(self.dimension)
        return self._al


def constrained_fitness(f, g) -> cma.ConstrainedFitnessAL:
    """pycma's augmented Lagrangian fitness of objective ``f`` and constraints ``g`` (<= 0
    feasible), quiet (no file loggers), without archives: ``update(es)`` every iteration."""
    return _ConstrainedFitnessAL(f, g, archives=False)
