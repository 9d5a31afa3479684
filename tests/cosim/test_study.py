"""Study files: parsing with errors that name the problem, the three designs, run ids."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from cosim.study import StudyError, list_studies, load_study

HEAD = 'scenario = "z-step"\n'
METRIC = '[metrics]\nmin_gap = { metric = "min_gap" }\n'


def study(tmp_path: Path, text: str, name: str = "s") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def test_shipped_studies_load_with_their_runs() -> None:
    names = {name for name, _ in list_studies()}
    assert {"payload", "tolerances-z-step", "tolerances-feed", "sampling-time"} <= names
    sizes = {name: len(load_study(name).runs("system")) for name in names}
    assert sizes["payload"] == 25 and sizes["tolerances-z-step"] == 64


@pytest.mark.parametrize("text, match", [
    ('design = "grid"\n', "missing scenario"),
    (HEAD + 'colour = 1\n[factors]\n"plant.k_theta" = [0.16]\n' + METRIC, "unknown key.*colour"),
    (HEAD + METRIC, "at least one factor"),
    (HEAD + '[factors]\n"plant.k_theta" = [0.16]\n', "at least one metric"),
    (HEAD + '[factors]\n"k_theta" = [0.16]\n' + METRIC, "'k_theta' is not 'component.variable'"),
    (HEAD + '[factors]\n"plant.k_theta" = []\n' + METRIC, "empty"),
    (HEAD + '[factors]\n"plant.k_theta" = { distribution = "uniform", low = 0.1, high = 0.2 }\n'
     + METRIC, 'needs design = "random" or "lhs"'),
    (HEAD + 'design = "lhs"\nsamples = 4\n[factors]\n"plant.k_theta" = { range = [0.1, 0.2], '
     'num = 3 }\n' + METRIC, "a range belongs to a grid"),
    (HEAD + 'design = "random"\n[factors]\n"plant.k_theta" = [0.16]\n' + METRIC,
     "needs samples >= 1"),
    (HEAD + 'design = "random"\nsamples = 3\n[factors]\n"plant.k_theta" = { distribution = '
     '"normal", mean = 0.16 }\n' + METRIC, "takes mean, std; missing std"),
    (HEAD + 'design = "random"\nsamples = 3\n[factors]\n"plant.k_theta" = { distribution = '
     '"weibull" }\n' + METRIC, "distribution must be one of uniform, normal, truncnorm"),
    (HEAD + 'design = "random"\nsamples = 3\n[factors]\n"plant.k_theta" = { distribution = '
     '"uniform", low = 0.2, high = 0.1 }\n' + METRIC, "low must be below high"),
    (HEAD + '[factors]\n"controller.z_ref" = [0.0]\n' + METRIC,
     "controller.z_ref are tabulated inputs of scenario z-step"),
    (HEAD + '[factors]\n"plant.k_theta" = [0.16]\n[metrics]\nx = { metric = "loudness" }\n',
     "unknown metric 'loudness'; known: overshoot"),
    (HEAD + '[factors]\n"plant.k_theta" = [0.16]\n[metrics]\nx = { metric = "overshoot", '
     'variable = "plant.z" }\n', "metric x: .*missing a required argument: 'start'"),
    (HEAD + '[factors]\n"plant.k_theta" = [0.16]\n[metrics]\nx = { metric = "min_gap", '
     'colour = 1 }\n', "unexpected keyword argument 'colour'"),
    (HEAD + '[factors]\n"plant.k_theta" = [0.16]\n[metrics]\nstatus = { metric = "min_gap" }\n',
     "column name.*status.*taken"),
    ('scenario = "nowhere"\n[factors]\n"plant.k_theta" = [0.16]\n' + METRIC,
     "scenario: unknown scenario 'nowhere'"),
    (HEAD + 'step = -1\n[factors]\n"plant.k_theta" = [0.16]\n' + METRIC, "step must be > 0"),
    (HEAD + '[factors]\n"plant.k_theta" = { rnage = [0.1, 0.2], num = 3 }\n' + METRIC,
     "expected a list, { range = .low, high., num = N } or .*; unknown key.s. rnage$"),
    (HEAD + '[factors]\n"plant.k_theta" = { range = [0.1, 0.2], num = 3, step = 1 }\n' + METRIC,
     "a range takes range and num; unknown step"),
    (HEAD + '[factors]\n"plant.k_theta" = [0.16]\n[metrics]\nx = { metric = "min_gap", '
     'start = "zero" }\n', "metric x: option start takes a number, got 'zero'"),
    (HEAD + '[factors]\n"plant.k_theta" = [0.16]\n[metrics]\nx = { metric = "min_gap", '
     'start = true }\n', "metric x: option start takes a number, got True"),
    (HEAD + '[factors]\n"plant.k_theta" = [0.16]\n[metrics]\nx = { metric = "min_gap", '
     'stop = nan }\n', "metric x: option stop takes a number, got nan"),
    (HEAD + '[factors]\n"plant.k_theta" = [0.16]\n[metrics]\nx = { metric = "mean", '
     'variable = 3 }\n', "metric x: option variable takes a text, got 3"),
    (HEAD + '[factors]\n"plant.k_theta" = [0.16]\n[metrics]\nx = { metric = "joint_peak_ratio", '
     'variable = "plant.z", first_joint = 0.1, joint_pitch = 0.5, sensors = "front" }\n',
     "option sensors takes a list of numbers, got 'front'"),
])
def test_bad_study_files_name_the_problem(tmp_path, text: str, match: str) -> None:
    with pytest.raises(StudyError, match=match):
        load_study(study(tmp_path, text))


def test_unknown_study_lists_the_known_ones() -> None:
    with pytest.raises(StudyError, match="unknown study 'nope'; known: .*payload"):
        load_study("nope")


def test_grid_is_the_full_factorial_in_declared_order(tmp_path) -> None:
    s = load_study(study(tmp_path, HEAD + '[factors]\n"plant.magnet_model" = [0, 1]\n'
                         '"plant.k_theta" = { range = [0.15, 0.17], num = 3 }\n' + METRIC))
    values = s.values()
    assert len(values) == 6
    assert [v["plant.magnet_model"] for v in values] == [0, 0, 0, 1, 1, 1]
    assert [v["plant.k_theta"] for v in values[:3]] == pytest.approx([0.15, 0.16, 0.17])


def test_random_draws_follow_the_seed_and_the_distributions(tmp_path) -> None:
    text = (HEAD + 'design = "random"\nsamples = 2000\nseed = {seed}\n[factors]\n'
            '"plant.k_theta" = {{ distribution = "normal", mean = 0.16, std = 0.004 }}\n'
            '"plant.body_mass" = {{ distribution = "truncnorm", mean = 50.0, std = 2.0, '
            'low = 49.0, high = 53.0 }}\n"plant.magnet_model" = [0, 1]\n')
    a = load_study(study(tmp_path, text.format(seed=1) + METRIC, "a")).values()
    again = load_study(study(tmp_path, text.format(seed=1) + METRIC, "b")).values()
    other = load_study(study(tmp_path, text.format(seed=2) + METRIC, "c")).values()
    assert a == again and a != other
    k = np.array([v["plant.k_theta"] for v in a])
    assert abs(k.mean() - 0.16) < 4 * 0.004 / np.sqrt(len(k)) and abs(k.std() / 0.004 - 1) < 0.1
    mass = np.array([v["plant.body_mass"] for v in a])
    assert mass.min() >= 49.0 and mass.max() <= 53.0
    models = [v["plant.magnet_model"] for v in a]
    assert set(models) == {0, 1} and 0.45 < np.mean(models) < 0.55


def test_latin_hypercube_puts_one_sample_in_every_stratum(tmp_path) -> None:
    n = 50
    s = load_study(study(tmp_path, HEAD + f'design = "lhs"\nsamples = {n}\nseed = 3\n'
                         '[factors]\n"plant.k_theta" = { distribution = "uniform", low = 0.1, '
                         'high = 0.2 }\n"plant.body_mass" = { distribution = "normal", '
                         'mean = 50.0, std = 1.0 }\n' + METRIC))
    values = s.values()
    k = np.array([v["plant.k_theta"] for v in values])
    assert sorted(np.floor((k - 0.1) / 0.1 * n).astype(int)) == list(range(n))
    from scipy.stats import norm
    u = norm.cdf([v["plant.body_mass"] for v in values], loc=50.0, scale=1.0)
    assert sorted(np.floor(u * n).astype(int)) == list(range(n))


def test_run_ids_name_system_scenario_and_values(tmp_path) -> None:
    text = HEAD + '[parameters]\n"plant.payload_y" = 0.1\n[factors]\n"plant.k_theta" = [0.15, 0.16]\n'
    s = load_study(study(tmp_path, text + METRIC, "a"))
    ids = [r.run_id for r in s.runs("system-1")]
    assert len(set(ids)) == 2
    assert ids == [r.run_id for r in load_study(study(tmp_path, text + METRIC, "b")).runs("system-1")]
    assert set(ids).isdisjoint(r.run_id for r in s.runs("system-2"))
    longer = load_study(study(tmp_path, text.replace(HEAD, HEAD + "stop_time = 2.0\n") + METRIC, "c"))
    assert set(ids).isdisjoint(r.run_id for r in longer.runs("system-1"))
    fixed = load_study(study(tmp_path, text.replace("0.1\n", "0.2\n") + METRIC, "d"))
    assert set(ids).isdisjoint(r.run_id for r in fixed.runs("system-1"))
    assert s.overrides(s.runs("x")[1]) == {"plant.payload_y": 0.1, "plant.k_theta": 0.16}


@pytest.mark.parametrize("text, match", [
    (HEAD + 'design = "lhs"\nsamples = 1000000000\n[factors]\n"plant.k_theta" = { distribution '
     '= "uniform", low = 0.1, high = 0.2 }\n', "samples = 1000000000 exceeds the cap of 1000000 "
     "runs"),
    (HEAD + '[factors]\n"plant.k_theta" = { range = [0.1, 0.2], num = 10000000000 }\n',
     "num = 10000000000 values alone exceed the cap of 1000000 runs"),
    (HEAD + '[factors]\n' + "".join(f'"plant.p{k}" = {{ range = [0.0, 1.0], num = 100 }}\n'
                                   for k in range(5)),
     "the grid has 100 x 100 x 100 x 100 x 100 = 10000000000 runs, more than the cap of 1000000"),
    (HEAD + '[factors]\n' + "".join(f'"plant.p{k}" = {{ range = [0.0, 1.0], num = 1000000 }}\n'
                                   for k in range(4)),
     "the grid has 1000000 x 1000000 x 1000000 x 1000000 = 1000000000000000000000000 runs"),
    (HEAD + '[factors]\n"plant.p0" = { range = [0.0, 1.0], num = 1000000 }\n'
     '"plant.p1" = [1.0, 2.0]\n', "the grid has 1000000 x 2 = 2000000 runs"),
])
def test_designs_over_the_cap_are_refused_before_anything_is_drawn(tmp_path, monkeypatch,
                                                                    text: str, match: str) -> None:
    """No range is built (np.linspace) nor any value drawn before the design's size is
    counted from the file: 4 ranges of a million values each are refused at once."""
    import cosim.study

    def no_drawing(*args, **kwargs):
        raise AssertionError("drawn")
    monkeypatch.setattr(cosim.study.np, "linspace", no_drawing)
    monkeypatch.setattr(cosim.study.Study, "values", no_drawing)
    started = time.perf_counter()
    with pytest.raises(StudyError, match=match):
        load_study(study(tmp_path, text + METRIC))
    assert time.perf_counter() - started < 1.0


def test_a_grid_within_the_cap_is_built_once_counted(tmp_path) -> None:
    text = HEAD + ('[factors]\n"plant.k_theta" = { range = [0.15, 0.17], num = 3 }\n'
                   '"plant.magnet_model" = [0, 1]\n' + METRIC)
    assert len(load_study(study(tmp_path, text), max_runs=6).runs("system")) == 6


def test_the_cap_can_be_moved(tmp_path) -> None:
    text = HEAD + '[factors]\n"plant.k_theta" = [0.15, 0.16, 0.17]\n' + METRIC
    assert len(load_study(study(tmp_path, text), max_runs=3).runs("system")) == 3
    with pytest.raises(StudyError, match="the grid has 3 = 3 runs, more than the cap of 2"):
        load_study(study(tmp_path, text), max_runs=2)
