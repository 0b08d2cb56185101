"""Reproducible OMPL solves: the seed is set before every solve and the work is counted, not timed.

A plan must be a function of (skill, request, seed), whatever the process did before and however busy the
machine is.  Two things in OMPL 2.0.1 (nanobind) stand in the way, and this module handles both:

- **Seeding.**  Every OMPL random generator (the planners', the samplers') takes its seed, when it is
  constructed, from one process-wide seed generator.  ``ou.RNG.setSeed(s)`` re-seeds that generator even after
  random numbers have been drawn (it then logs "Random number generation already started ..." at error level,
  yet still re-seeds); so calling it *before the space, the setup and the planner are constructed* makes every
  generator of that solve start from the same state.  :func:`reseed` does that with the log silenced for the
  one call.  Checked by ``tests/test_planning_determinism.py`` (the same request in one process, repeated and
  shuffled, and in a second process under CPU load).
- **Budgets.**  A wall-clock limit makes the result depend on the machine's load.  :func:`solve` terminates on
  the number of planner iterations (calls of the termination condition, one per planner loop — deterministic
  given the seed) and on a stall rule in iterations (once an exact solution exists, stop when the best cost has
  not improved by ``stall_improvement`` for ``stall_iterations`` iterations).  A wall-clock cap remains only as
  a safety net; when it is what stopped the planner, :class:`SolveOutcome` says so (``time_capped``) and the
  result is no longer guaranteed to be reproducible.
- **Seconds as work.**  A request's ``planning_time`` (the tool-space detours' share of the planning) is turned
  into planner iterations at a fixed nominal rate (:func:`iterations_for`, :data:`NOMINAL_ITERATION_RATE`), not
  timed: more planning time buys a longer search, on any machine at any load, and the wall-clock cap of each
  search (:data:`DETOUR_TIME_CAP`) lies far above what that work takes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from core.errors import ConfigurationError

__all__ = [
    "DETOUR_TIME_CAP",
    "NOMINAL_ITERATION_RATE",
    "WorkBudget",
    "SolveOutcome",
    "iterations_for",
    "reseed",
    "solve",
    "ompl_seed",
    "set_endpoints",
]

#: Planner iterations a tool-space detour search gets per second of ``PlanRequest.planning_time``.  Measured on a
#: shared 2-vCPU Intel Xeon (BIT*, 3-D, one obstacle, the whole 20 000-iteration budget without the stall rule):
#: about 23 000 iterations/s around a sphere and 12 500 around a box, so a search given ``planning_time`` seconds
#: of work usually ends well within that many seconds there, and takes longer only on a slower or busier machine —
#: with the same result.
NOMINAL_ITERATION_RATE = 10_000

#: Wall-clock safety cap (s) of one tool-space detour search: far above what its iteration budget takes (at most
#: ``PlanOptions.ompl_max_iterations`` = 20 000 iterations, 0.9–1.6 s on that machine); reached only by a search
#: that would run away, and then reported (``ompl_time_capped``).
DETOUR_TIME_CAP = 60.0


@dataclass(frozen=True)
class WorkBudget:
    """How much work one OMPL solve may do.

    Attributes
    ----------
    max_iterations : int
        Planner iterations (termination-condition evaluations) before the solve stops.
    stall_iterations : int or None
        Once an exact solution exists, stop after this many iterations without a relative improvement of
        ``stall_improvement`` of the best cost (``None``: use all of ``max_iterations``).
    stall_improvement : float
        Relative cost decrease that counts as an improvement.
    time_cap : float
        Wall-clock safety cap (s).  Hitting it is reported, never silent; a capped solve is not reproducible.
    """

    max_iterations: int = 20000
    stall_iterations: int | None = 400
    stall_improvement: float = 0.02
    time_cap: float = 10.0

    def __post_init__(self) -> None:
        if int(self.max_iterations) < 1:
            raise ConfigurationError(f"max_iterations must be ≥ 1, got {self.max_iterations!r}")
        if self.stall_iterations is not None and int(self.stall_iterations) < 1:
            raise ConfigurationError(f"stall_iterations must be ≥ 1 or None, got {self.stall_iterations!r}")
        if not (np.isfinite(self.time_cap) and self.time_cap > 0):
            raise ConfigurationError(f"time_cap must be a positive number of seconds, got {self.time_cap!r}")
        if not (0.0 <= self.stall_improvement < 1.0):
            raise ConfigurationError(f"stall_improvement must lie in [0, 1), got {self.stall_improvement!r}")


@dataclass(frozen=True)
class SolveOutcome:
    """What stopped an OMPL solve and how much work it did.

    Attributes
    ----------
    status : str
        OMPL's planner status.
    iterations : int
        Termination-condition evaluations (planner iterations).
    solve_time : float
        Wall-clock seconds (reported, never used to decide anything but the cap).
    time_capped : bool
        The wall-clock cap stopped the solve (the result may then differ between runs).
    stopped_by : str
        ``"stall"``, ``"iterations"``, ``"time cap"`` or ``"planner"`` (the planner finished on its own).
    """

    status: str
    iterations: int
    solve_time: float
    time_capped: bool
    stopped_by: str


def iterations_for(planning_time: float, searches: int, max_iterations: int) -> int:
    """The iteration budget of each of ``searches`` detour searches sharing ``planning_time`` seconds of nominal
    work: ``⌈planning_time · NOMINAL_ITERATION_RATE / searches⌉``, at most ``max_iterations`` (and at least 1).

    A function of the request alone (never of the clock), so the budget — and with the seed the detour — is the
    same in any process at any load.
    """
    if not (np.isfinite(planning_time) and planning_time > 0):
        raise ConfigurationError(f"planning_time must be a positive number of seconds, got {planning_time!r}")
    if int(searches) < 1 or int(max_iterations) < 1:
        raise ConfigurationError(f"searches and max_iterations must be ≥ 1, got {searches!r}, {max_iterations!r}")
    # the 1e-9 keeps 0.07 s (700.0000000000001 iterations in floating point) at 700
    share = int(np.ceil(float(planning_time) * NOMINAL_ITERATION_RATE / int(searches) - 1e-9))
    return max(1, min(int(max_iterations), share))


def set_endpoints(setup, space, start, goal) -> None:  # type: ignore[no-untyped-def]
    """Give an OMPL SimpleSetup over a real-vector ``space`` its start and goal states (one coordinate per entry)."""
    s_state, g_state = space.allocState(), space.allocState()
    for i in range(len(start)):
        s_state[i] = float(start[i])
        g_state[i] = float(goal[i])
    setup.setStartAndGoalStates(s_state, g_state)


def ompl_seed(seed: int) -> int:
    """The OMPL seed for a request seed: OMPL refuses 0, so ``seed mod (2³¹ − 1) + 1``."""
    return int(seed) % (2**31 - 1) + 1


def reseed(seed: int) -> None:
    """Re-seed OMPL's process-wide seed generator; call it before constructing the space and the planner."""
    from ompl import util as ou

    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)  # the "already started" message is expected here: the re-seed still happens
    try:
        ou.RNG.setSeed(ompl_seed(seed))
    finally:
        ou.setLogLevel(level)


def solve(setup, planner, budget: WorkBudget, acceptable: Callable[[], bool] | None = None) -> SolveOutcome:
    """Run ``setup.solve`` under ``budget``.

    Parameters
    ----------
    setup : ompl.geometric.SimpleSetup
        Fully configured (space, validity, objective, planner, start and goal).
    planner : ompl.base.Planner
        The planner given to ``setup`` (its ``bestCost`` drives the stall rule when it has one).
    budget : WorkBudget
    acceptable : callable, optional
        Asked when the stall rule stops the solve (the best path is then ``setup.getSolutionPath()``): ``False``
        resumes the search — the planner keeps its tree — with the stall counter restarted, until the
        iteration budget or the cap.  The stall rule thus only ends a search whose best path is acceptable.

    Returns
    -------
    SolveOutcome
    """
    from ompl import base as ob

    t0 = time.perf_counter()
    cap = t0 + float(budget.time_cap)
    state = {"n": 0, "best": np.inf, "since": 0, "why": "planner"}
    has_cost = hasattr(planner, "bestCost")
    stall = None if budget.stall_iterations is None else int(budget.stall_iterations)
    rel = float(budget.stall_improvement)
    max_it = int(budget.max_iterations)

    def stop() -> bool:
        state["n"] += 1
        n = state["n"]
        if n > max_it:
            state["why"] = "iterations"
            return True
        if stall is not None and has_cost:
            c = float(planner.bestCost().value())  # infinite until the goal is connected
            if np.isfinite(c) and c < state["best"] * (1.0 - rel):
                state["best"], state["since"] = c, n
            if np.isfinite(state["best"]) and n - state["since"] >= stall:
                state["why"] = "stall"
                return True
        if (n & 63) == 0 and time.perf_counter() >= cap:
            state["why"] = "time cap"
            return True
        return False

    status = setup.solve(ob.PlannerTerminationCondition(stop))
    while state["why"] == "stall" and acceptable is not None and not acceptable():
        state["since"], state["why"] = state["n"], "planner"  # search on from the same tree
        status = setup.solve(ob.PlannerTerminationCondition(stop))
    return SolveOutcome(
        status=str(status),
        iterations=int(state["n"]),
        solve_time=time.perf_counter() - t0,
        time_capped=state["why"] == "time cap",
        stopped_by=str(state["why"]),
    )
