"""The feed comes to rest on plants the controller does not know: a seeded family of runs
through both FMUs, thrust constant +-5 %, cogging +-20 %, drag +-20 %, 0-40 kg, both
magnet models, one to three consecutive moves of 1 to 83 grid steps either way.

Each move must arrive (the drives off before the next one), end within 1 mm of its rest
position with a swing of at most 1 mm peak-to-peak, switch the drives on once (no hunting)
and never touch the rail. The cases are drawn here, not picked: `CASES` from seed 30.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cosim.master import RunResult, simulate
from cosim.scenario import InputTable, load_scenario
from cosim.system import PRODUCT_SYSTEM, load_system
from plant import PlantParameters

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

GRID_STEPS = (1, 2, 3, 5, 10, 33, 83)
GRID = PlantParameters().electrical_period  # m: the rest positions (6 cm)
MOVE_TIME = 12.0  # s from one move's reference step to the next (5 m take about 7.5 s)
SWING_WINDOW = 4.0  # s at the end of each move
RECORD = ["plant.x", "plant.P_cu_prop", "plant.contact", "controller.x_target"]


def draw_cases(seed: int, per_model: int) -> list[dict]:
    """Plant deviations and moves, uniform over the ranges, ``per_model`` cases for each
    magnet model."""
    rng = np.random.default_rng(seed)
    nominal = PlantParameters()
    cases = []
    for model in ("linear", "nonlinear"):
        for _ in range(per_model):
            kt, cogging, drag = (float(v) for v in (rng.uniform(0.95, 1.05),
                                                    *rng.uniform(0.8, 1.2, 2)))
            moves = [float(GRID * rng.choice(GRID_STEPS) * rng.choice((-1, 1)))
                     for _ in range(rng.integers(1, 4))]
            cases.append({"moves": moves, "parameters": {
                "plant.magnet_model": model,
                "plant.thrust_constant": nominal.thrust_constant * kt,
                "plant.cogging_fundamental": nominal.cogging_fundamental * cogging,
                "plant.cogging_second_harmonic": nominal.cogging_second_harmonic * cogging,
                "plant.iron_loss_magnets_ref": nominal.iron_loss_magnets_ref * drag,
                "plant.iron_loss_drives_ref": nominal.iron_loss_drives_ref * drag,
                "plant.payload_mass": float(rng.uniform(0.0, 40.0))}})
    return cases


CASES = draw_cases(seed=30, per_model=6)


def run_case(case: dict) -> RunResult:
    """The moves one after another, MOVE_TIME apart, from 0.2 s."""
    targets = np.cumsum(case["moves"])
    times = 0.2 + MOVE_TIME * np.arange(len(targets))
    base = load_scenario("feed-move")
    scenario = dataclasses.replace(
        base, parameters={}, stop_time=float(times[-1] + MOVE_TIME),
        inputs=(InputTable("controller.x_ref", (0.0, *times), (0.0, *targets)),))
    return simulate(load_system(PRODUCT_SYSTEM), scenario, overrides=case["parameters"],
                    record=RECORD)


def case_id(case: dict) -> str:
    p = case["parameters"]
    return (f"{p['plant.magnet_model']}-kt{p['plant.thrust_constant'] / 0.06:.3f}-"
            f"{p['plant.payload_mass']:.0f}kg-" + "+".join(f"{m:g}" for m in case["moves"]))


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_every_move_comes_to_rest_within_1_mm(case: dict) -> None:
    result = run_case(case)
    assert result.completed, result.message
    time, x = result.column("time"), result.column("plant.x")
    driven = result.column("plant.P_cu_prop") > 1e-6
    target = result.column("controller.x_target")
    assert not result.column("plant.contact").any()
    for k in range(len(case["moves"])):
        start = 0.2 + MOVE_TIME * k
        move = (time > start) & (time <= start + MOVE_TIME)
        ends = move & (time >= start + MOVE_TIME - SWING_WINDOW)
        where = f"move {k + 1} to {target[move][-1]:.2f} m"
        switched_on = np.count_nonzero(np.diff(driven[move].astype(int)) > 0)
        assert switched_on == 1, f"{where}: the drives switched on {switched_on} times"
        assert not driven[ends].any(), f"{where}: no rest within {MOVE_TIME} s"
        final = x[move & (time >= start + MOVE_TIME - 1.0)].mean() - target[move][-1]
        swing = np.ptp(x[ends])
        assert abs(final) <= 1e-3, f"{where}: at rest {final * 1e3:.2f} mm from it"
        assert swing <= 1e-3, f"{where}: a swing of {swing * 1e3:.2f} mm peak-to-peak"
