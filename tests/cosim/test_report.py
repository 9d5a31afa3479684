"""The paper's bands (section VI), asserted on co-simulation runs of every experiment with
both magnet models, and the report that `maglev report` writes from them."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from plant import PlantParameters
from plant.losses import iron_drag

from cosim.report import BANDS as report_bands
from cosim.report import MODELS, make_report
from tests.cosim.conftest import ideal_drive_copper

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

#: bands the model misses for physical reasons written in cosim/report.py NOTES
MISSED = {"levitation power: average during the move", "10 m/s cruise: total power"}


@pytest.fixture(scope="module")
def report(product_system, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("report")
    assert make_report(out, quiet=True) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    return {"out": out, "metrics": {(m["name"], m["model"]): m for m in metrics}}


#: the bands the model meets: all of the report's but the missed ones
BANDS = [band.name for band in report_bands if band.name not in MISSED]


def test_the_report_holds_the_papers_23_statements() -> None:
    """Section VI's statements the report checks (README: 44 of 46 values, 23 for each
    magnet model), the missed ones among them."""
    names = [band.name for band in report_bands]
    assert len(names) == len(set(names)) == 23 and MISSED <= set(names)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("name", BANDS)
def test_band(report: dict, name: str, model: str) -> None:
    m = report["metrics"][(name, model)]
    assert m["pass"] and m["value"] is not None, m


@pytest.mark.parametrize("model", MODELS)
def test_missed_bands_are_reported_as_missed_with_their_reason(report: dict, model: str) -> None:
    page = (report["out"] / "README.md").read_text()
    for name in MISSED:
        m = report["metrics"][(name, model)]
        assert not m["pass"] and f"| {name} |" in page
    average = report["metrics"][("levitation power: average during the move", model)]["value"]
    assert 30.0 < average < 35.0  # 30 W electronics + under a watt of compensation
    total = report["metrics"][("10 m/s cruise: total power", model)]["value"]
    # the parts the model has: periphery, iron losses at 10 m/s, ideal six-step copper at
    # the 50 N drag, levitation electronics, and at most a few watts of coil copper
    p = PlantParameters()
    parts = (p.periphery_power + p.iron_loss_magnets_ref + p.iron_loss_drives_ref
             + ideal_drive_copper(p, iron_drag(p, 10.0)) + p.electronics_power)
    assert parts < total < parts + 5.0
    assert "Levitation power during the 2 m move" in page and "Total power at 10 m/s" in page


def test_report_has_the_figures(report: dict) -> None:
    for name in ("fig7_steps", "fig8_feed", "fig9_power", "losses_10ms", "liftoff_suitcase"):
        assert (report["out"] / f"{name}.png").stat().st_size > 20_000
    assert len(report["metrics"]) == 2 * (len(BANDS) + len(MISSED))


def test_readme_shows_the_current_table(report: dict) -> None:
    from cosim import docs
    page = (report["out"] / "README.md").read_text()
    table = page[page.index("| quantity |"):page.index("## Figures")].strip()
    readme = (docs.ROOT / "README.md").read_text()
    assert docs.block(readme, "report-metrics") == table, "run `make docs`"


def test_z_overshoot_comes_from_the_design_not_the_unbalanced_mass() -> None:
    """The report's note: the z step overshoots as the dominant pair (zeta = 0.5) does,
    with or without the centre-of-gravity offsets the paper blames for it."""
    import math

    from cosim.metrics import overshoot
    from verification.twin import run
    from plant import PlantParameters

    def z_overshoot(params: PlantParameters) -> float:
        r = run(0.6, lambda t: {"z_ref": 1e-3} if t >= 0.2 else {}, plant_params=params)
        return 100 * overshoot(r["time"], r["z"], 0.2, 0.0, 1e-3)

    unbalanced = z_overshoot(PlantParameters())
    assert PlantParameters().cog_offset_x != 0.0 and PlantParameters().cog_offset_y != 0.0
    balanced = z_overshoot(PlantParameters(cog_offset_x=0.0, cog_offset_y=0.0))
    pure_pair = 100 * math.exp(-math.pi * 0.5 / math.sqrt(1 - 0.25))  # 16.3 %
    assert abs(unbalanced - balanced) < 0.05
    assert abs(balanced - pure_pair) < 1.0


def test_the_rows_that_hold_by_a_parameter_choice_are_marked_with_why() -> None:
    """Drive copper, the rest grid, the standstill power, the iron losses and the drag at
    10 m/s follow from parameters chosen to give them; the table says so and the notes say
    why, the other rows test physics."""
    from cosim.report import NOTES, Metric, table

    chosen = {b.name for b in report_bands if b.set_by}
    assert chosen == {"2 m move: target (nearest rest position to 2 m)",
                      "levitation power at standstill", "10 m/s cruise: thrust to hold the speed",
                      "10 m/s cruise: iron losses", "10 m/s cruise: drive copper losses"}
    rows = table([Metric(b.name, "1", b.paper, (0.0, 1.0), 0.5, "linear", b.set_by)
                  for b in report_bands]).splitlines()[2:]
    for band, row in zip(report_bands, rows):
        assert row.endswith("| a parameter choice |" if band.set_by else "| physics |"), row
        assert (f"*{band.name}*: {band.set_by}" in NOTES) == bool(band.set_by)


def test_a_copper_optimal_split_would_lose_18_3_w_where_equal_currents_lose_20_3() -> None:
    """The drive copper row's note: currents in proportion to the thrust constants (1 for
    the front drives, s for the rear) minimise sum R I^2 at a given thrust, which is
    (1 + s)^2 / (2 (1 + s^2)) = 0.9 of the equal split's loss at s = 0.5 (checked against a
    numerical minimisation)."""
    from scipy.optimize import minimize

    p = PlantParameters()
    s, thrust = p.rear_drive_ratio, iron_drag(p, 10.0)
    equal = ideal_drive_copper(p, thrust)
    k = 3.0 / math.pi * p.thrust_constant * p.drive_turns * np.array([1, 1, s, s])
    loss = minimize(lambda i: 2 * p.drive_phase_resistance * i @ i, np.full(4, 3.0),
                    constraints={"type": "eq", "fun": lambda i: k @ i - thrust}).fun
    assert loss / equal == pytest.approx((1 + s) ** 2 / (2 * (1 + s * s)), rel=1e-6)
    assert (equal, loss) == (pytest.approx(20.3, abs=0.05), pytest.approx(18.3, abs=0.05))
