"""tuning: automatic gain optimisation for vbi-jax controllers, by gradients through the rollout.

``tune(vehicle, bridge, controller, speeds=..., force_limit=...)`` returns a
:class:`TuneResult` whose ``.controller`` is ready for ``vbi_jax.simulate``;
``pareto`` traces the comfort-versus-force front over a range of force limits.
Objectives live in :mod:`tuning.objectives`, the gain coordinates in :mod:`tuning.gains`,
the problem (entries, groups, cost) in :mod:`tuning.problem` and the optax loop in
:mod:`tuning.optimize`.
"""

from . import objectives
from .gains import GainSpace, default_gains, gain_space
from .objectives import Objective, parse, weighted
from .pareto import ParetoResult, pareto
from .problem import scenario_grid
from .tuner import TuneResult, actuator_bandwidth, tune

__all__ = ["tune", "TuneResult", "pareto", "ParetoResult", "actuator_bandwidth", "objectives", "Objective", "parse", "weighted",
           "GainSpace", "gain_space", "default_gains", "scenario_grid"]
