"""An independent optimum of the plan's problem: dynamic programming over (position, speed).

CMA-ES gives no certificate, so its plan is checked against this solver. It shares **no code
with the engine**: the model is written here again from the paper's equations and the plain data
of the line, the train and the wind — no import of ``sim/``, ``model/forces.py``,
``model/energy.py``, ``model/track_profile.py`` or of any module that reaches them
(``tests/test_architecture.py`` walks the import graph of every module here). Its answer is a run
of its own integrator, a command of the plan's decision space; :mod:`train_advisory.planning.gap`
re-simulates it on the engine.

One concept a module:

- :mod:`.model`: the forces, the power and the whole-train limit, from the plain data;
- :mod:`.integrator`: RK4 in position (and in speed onto the kinks and the ends) over a segment;
- :mod:`.problem`: the problem as plain data, and the grids;
- :mod:`.free_dp`: the free DP, its transitions, backward and forward passes;
- :mod:`.rule_dp`: the DP under the driveability rule;
- :mod:`.solve`: the searches for the time price and the price per change of kind, refinement;
- :mod:`.solution`: the answer, what its energy is, and its error estimate.

How it is used and what it measured: docs/optimiser.md ("Reference optimum").
"""

from train_advisory.planning.reference.free_dp import ReferenceRun
from train_advisory.planning.reference.integrator import CommandRun, Discretised, simulate_command
from train_advisory.planning.reference.problem import GRIDS, GridSettings, ReferenceProblem
from train_advisory.planning.reference.rule_dp import UNREACHABLE, phase_minimum_segments
from train_advisory.planning.reference.solution import ReferenceSolution, ReferencesWithError, ReferenceWithError
from train_advisory.planning.reference.solve import solve_reference, solve_references, solve_with_error

__all__ = ["GRIDS", "UNREACHABLE", "CommandRun", "Discretised", "GridSettings", "ReferenceProblem", "ReferenceRun",
           "ReferenceSolution", "ReferenceWithError", "ReferencesWithError", "phase_minimum_segments",
           "simulate_command", "solve_reference", "solve_references", "solve_with_error"]
