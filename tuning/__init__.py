"""tuning: automatic gain optimisation for vbi-jax controllers, by gradients through the rollout.

``tune(vehicle, bridge, controller, speeds=...)`` returns a :class:`TuneResult` whose
``.controller`` (with its actuator) is ready for ``vbi_jax.simulate``, measured on a held-out
:class:`Holdout` set where one is given; ``evaluate`` measures a controller as ``tune`` measures its
start (with a tuning's arguments, by that tuning's compiled report program); ``pareto`` traces the
comfort-versus-force front over a range of force limits.  The option objects: :class:`Gains` (which
gains, bounds, per actuator), :class:`Optimizer`, :class:`Checkpoint` and the objective
(:class:`Objective`, or a string such as ``"rms_body_acc+1e-5*rms_force"``); the crossings are a
:class:`vbi_jax.Run`.  Objectives in :mod:`tuning.objectives`, the gain coordinates in
:mod:`tuning.gains`, the problem (entries, groups, cost) in :mod:`tuning.problem`, its reports at given gains
in :mod:`tuning.measure`, the optax step in
:mod:`tuning.optimize` and its host loop in :mod:`tuning.loop`.
"""

from . import objectives
from .checkpoint import Checkpoint
from .constraints import Constraints
from .gains import Gains, GainSpace, default_gains, gain_space
from .objectives import Objective, parse, weighted
from .optimize import Optimizer
from .pareto import ParetoResult, pareto
from .problem import scenario_grid
from .result import Settings, TuneResult
from .tuner import Holdout, evaluate, tune

__all__ = ["tune", "evaluate", "Holdout", "TuneResult", "Settings", "Constraints", "pareto", "ParetoResult", "Gains", "Optimizer", "Checkpoint",
           "objectives", "Objective", "parse", "weighted", "GainSpace", "gain_space", "default_gains",
           "scenario_grid"]
