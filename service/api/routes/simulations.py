"""Closed-loop simulation checks of trajectories."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, status
from fastapi.responses import JSONResponse

from service.api.deps import ComputeDep, SkillDep, StoreDep
from service.api.errors import FieldProblem
from service.api.routes.common import require_ready, skill_ref
from service.api.routes.trajectories import plan_and_store
from service.compute import simulate_task
from service.schemas import MAX_SIMULATED_SECONDS, ErrorPublic, SimulationReportPublic, SimulationRequest
from service.store import SkillRecord

router = APIRouter(prefix="/skills/{skill_id}/simulations", tags=["simulations"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorPublic, "description": "no such skill or trajectory"},
    409: {"model": ErrorPublic, "description": "the skill is not trained yet (or failed)"},
    422: {"model": ErrorPublic, "description": "invalid request, or the trajectory request is infeasible"},
    503: {"model": ErrorPublic, "description": "a worker process died or timed out; retry"},
}


# The closed loop of each robot tracks the first positions of the trajectory: x, y, z for the UAV and the Panda's
# end effector, x, y for the car.  A skill with fewer dimensions cannot be simulated on that robot.
_ROBOT_DIMS = {"uav": 3, "panda": 3, "car": 2}


def _check_robot(record: SkillRecord, robot: str | None) -> None:
    need = _ROBOT_DIMS.get(robot or "")
    if need is not None and record.n_dims < need:
        raise FieldProblem(
            "body.robot",
            f"{robot} needs trajectories of at least {need} dimensions but the skill has {record.n_dims}; "
            f"choose a robot for {record.n_dims}-D positions"
            + (" (car)" if record.n_dims == 2 else ""),
        )


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=SimulationReportPublic,
    responses=_ERRORS,
    summary="execute a trajectory with a controller in simulation",
)
def create_simulation(record: SkillDep, body: SimulationRequest, store: StoreDep, compute: ComputeDep) -> JSONResponse:
    """Run the MPC tracking controller on the robot model: collisions, tracking error, envelope, limits, goal."""
    require_ready(record)
    _check_robot(record, body.robot or record.config.get("robot"))  # before any planning
    if body.trajectory_id is not None:
        stored = store.get_trajectory(body.trajectory_id)
        if stored is None or stored.skill_id != record.id:
            raise HTTPException(
                status.HTTP_404_NOT_FOUND, f"skill {record.id} has no trajectory {body.trajectory_id!r}"
            )
        trajectory: dict[str, Any] = {**stored.result, "request": stored.request}
        trajectory_id = stored.id
    elif body.trajectory_request is not None:
        request = body.trajectory_request
        if request.robot is None and body.robot is not None:  # plan for the robot that will execute it
            request = request.model_copy(update={"robot": body.robot})
        planned = plan_and_store(record, request, store, compute)
        trajectory_id = planned.id
        trajectory = {**planned.as_dict(), "request": planned.request}
    else:  # excluded by SimulationRequest's validator; kept so the branches are exhaustive
        raise FieldProblem("body", "give exactly one of trajectory_id and trajectory_request")
    times = trajectory.get("t") or [0.0]
    if times[-1] - times[0] > MAX_SIMULATED_SECONDS:
        raise FieldProblem(
            "body.trajectory_id" if body.trajectory_id else "body.trajectory_request.duration_scale",
            f"the trajectory lasts {times[-1] - times[0]:.1f} s; "
            f"simulations are limited to {MAX_SIMULATED_SECONDS:.0f} s",
        )
    robot = body.robot or trajectory.get("robot") or record.config.get("robot")
    if robot in (None, "none"):
        raise FieldProblem("body.robot", "no robot given and the skill has none configured; give uav, car or panda")
    _check_robot(record, robot)
    disturbances = body.disturbances.model_dump(mode="json")
    report = compute.run(simulate_task, skill_ref(store.url, record), trajectory, None, robot, disturbances)
    request = body.model_dump(mode="json")
    simulation_id = store.save_simulation(record.id, trajectory_id, request, report)
    public = {**report, "id": simulation_id, "skill_id": record.id, "trajectory_id": trajectory_id, "robot": robot}
    return JSONResponse(public, status_code=status.HTTP_201_CREATED)


@router.get("/{simulation_id}", response_model=SimulationReportPublic, responses={404: _ERRORS[404]})
def get_simulation(record: SkillDep, simulation_id: str, store: StoreDep) -> JSONResponse:
    stored = store.get_simulation(simulation_id) if len(simulation_id) <= 64 else None
    if stored is None or stored.skill_id != record.id:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"skill {record.id} has no simulation {simulation_id!r}")
    robot = stored.result.get("robot") or stored.request.get("robot")
    return JSONResponse(
        {
            **stored.result,
            "id": stored.id,
            "skill_id": stored.skill_id,
            "trajectory_id": stored.trajectory_id,
            "robot": robot,
        }
    )
