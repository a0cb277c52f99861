"""Control: the MPC machinery (:mod:`.mpc`) and the stages of a mission (:mod:`.stages`).

The names a researcher needs are re-exported here.
"""

from tubeherd.control.mpc.backends import BACKENDS, register_backend
from tubeherd.control.mpc.controller import (
    MPCController,
    SolveRecord,
    SolverStats,
    StepRecord,
    object_circle,
)
from tubeherd.control.mpc.transcription import MPCResult, ShootingProblem
from tubeherd.control.stages import (
    STAGES,
    EnvelopingController,
    EnvelopingProblem,
    TransportController,
    TransportProblem,
    default_stages,
    register_stage,
)

__all__ = [
    "BACKENDS",
    "STAGES",
    "EnvelopingController",
    "EnvelopingProblem",
    "MPCController",
    "MPCResult",
    "ShootingProblem",
    "SolveRecord",
    "SolverStats",
    "StepRecord",
    "TransportController",
    "TransportProblem",
    "default_stages",
    "object_circle",
    "register_backend",
    "register_stage",
]
