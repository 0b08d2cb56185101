"""Simulated benchmark suites with ground-truth phase boundaries (Sec 3.2 and Appendix A.2).

Every simulator drives a dynamic model with a simulated operator and returns a :class:`DomainData`
(demonstrations, boundaries, dt, subjects, metadata):

============  ========  ==================================================  =====================  ===========
suite         rate      task                                                observations           M
============  ========  ==================================================  =====================  ===========
UAV-Sim       100 Hz    take-off–lift–cruise–drop / gate-pass–loiter–…      (x, y, z) + yaw        6 × 4 = 24
AV-Sim        10 Hz     slow-down–wait–turn at an intersection              (x, y) + heading       8 × 4 = 32
Manip-Sim     100 Hz    grasp–align–insert (square-nut-like)                end-effector (x, y, z) 5 × 4 = 20
Stress        50 Hz     1-DoF, 2 or 3 segments                              1-D                    50, 80/20
============  ========  ==================================================  =====================  ===========

Sizes and rates are keyword arguments, so tests and ``--quick`` runs build small versions.
"""

from benchmarks.domains.av import av
from benchmarks.domains.common import (
    DomainData,
    DwellLaw,
    SubjectStyle,
    add_noise,
    demo_grid,
    drop_samples,
    time_warp,
)
from benchmarks.domains.manip import manip
from benchmarks.domains.stress import split_indices, stress
from benchmarks.domains.uav import uav

__all__ = [
    "DomainData",
    "DwellLaw",
    "SubjectStyle",
    "uav",
    "av",
    "manip",
    "stress",
    "split_indices",
    "time_warp",
    "add_noise",
    "drop_samples",
    "demo_grid",
]
