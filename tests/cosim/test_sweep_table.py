"""The sweep's result table as `--resume` reads it, and the checks before the first run:
damaged rows set aside with why, rows of another design refused, a failed write cut back
to the row before; values, types, ranges and the step checked against the system's model
descriptions (no FMU runs here)."""
from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from cosim import sweep as sweeping
from cosim.study import StudyError, load_study
from cosim.sweep import SET_ASIDE, Table, bundle, check_study, check_table, columns_of
from cosim.system import load_system

STUDY = """scenario = "z-step"
stop_time = 0.3
[factors]
"plant.payload_mass" = [0.0, 20.0]
"plant.magnet_model" = [0, 1]
[metrics]
min_gap = { metric = "min_gap" }
peak_current = { metric = "peak_coil_current" }
"""


@pytest.fixture
def study(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(STUDY)
    return load_study(path)


def row(run, status: str = "completed", gap: float = 0.003, current: float = 2.5) -> dict:
    return {"run_id": run.run_id, "index": run.index, **run.factors, "status": status,
            "message": "", "min_gap": gap, "peak_current": current, "wall_seconds": 0.25}


def written(tmp_path: Path, study, rows: list[dict]) -> tuple[Path, list, dict]:
    """A table of these rows as a sweep writes it, and the design."""
    runs = study.runs("system")
    design = {r.run_id: r for r in runs}
    table = Table(tmp_path / "runs.csv", columns_of(study), False, design)
    for r in rows:
        table.append(r)
    table.close([r.run_id for r in runs])
    return tmp_path / "runs.csv", runs, design


def test_a_table_reads_back_as_it_was_written(tmp_path, study) -> None:
    runs = study.runs("system")
    path, _, design = written(tmp_path, study, [row(r, gap=0.1 + 1e-17 * r.index)
                                                 for r in runs])
    found = check_table(path.read_bytes(), columns_of(study), design)
    assert found.header == columns_of(study) and not found.set_aside and not found.foreign
    assert [found.rows[r.run_id] for r in runs] == [row(r, gap=0.1 + 1e-17 * r.index)
                                                    for r in runs]


@pytest.mark.parametrize("damage, why", [
    (lambda line: line[:len(line) // 2], "torn: "),
    (lambda line: line.replace(b",0.003,", b",abc,"), "not a number: min_gap is 'abc'"),
    (lambda line: line.replace(b",0.003,", b",nan,"), "not a number: min_gap is 'nan'"),
    (lambda line: line.replace(b",0.003,", b",,"), "not a number: min_gap is empty"),
    (lambda line: line.replace(b"completed", b"compl\x00ted"), "NUL bytes"),
    (lambda line: line.replace(b"completed", b"finished"), "unknown status: 'finished'"),
    (lambda line: line.replace(b",20.0,", b",\xff\xfe,"), "not UTF-8 text"),
    (lambda line: line.replace(b",20.0,", b",21.0,"), "not the design's values"),
    (lambda line: b"x" + line[1:], "bad run id"),
    (lambda line: line[:-1], "torn: the last line has no line break"),  # 0.25 cut to 0.2
    (lambda line: line[:-2], "torn: the last line has no line break"),  # 0.25 cut to 0.
    (lambda line: (b"1" if line[:1] == b"0" else b"0") + line[1:], "bad run id: "),  # a typo
    (lambda line: line[:2] + line[3:4] + line[2:3] + line[4:], "bad run id: "),  # swapped
])
def test_damaged_rows_are_set_aside_with_why(tmp_path, study, damage, why) -> None:
    runs = study.runs("system")
    path, _, design = written(tmp_path, study, [row(r) for r in runs])
    lines = path.read_bytes().split(b"\r\n")
    index = 3  # the row of runs[2]: 20 kg, magnet model 0
    assert damage(lines[index]) != lines[index]
    lines[index] = damage(lines[index])
    if why.startswith("torn: "):
        lines = lines[:index + 1]  # the last line, cut
    found = check_table(b"\r\n".join(lines), columns_of(study), design)
    assert [(line, reason[:len(why)]) for line, reason, _ in found.set_aside] == [(index + 1, why)]
    kept = {r.run_id for r in runs} - {runs[index - 1].run_id}
    if why.startswith("torn: "):
        kept -= {runs[3].run_id}
    assert set(found.rows) == kept and not found.foreign


def test_a_stray_quote_sets_aside_one_line_not_the_rest(tmp_path, study) -> None:
    runs = study.runs("system")
    path, _, design = written(tmp_path, study, [row(r) for r in runs])
    lines = path.read_bytes().split(b"\r\n")
    lines.insert(2, b'"garbage \xc3\xa9 with a quote')
    found = check_table(b"\r\n".join(lines), columns_of(study), design)
    assert [(line, reason) for line, reason, _ in found.set_aside] == [
        (3, "not CSV: unbalanced quotes")]
    assert set(found.rows) == {r.run_id for r in runs}


def test_resuming_sets_damaged_rows_aside_and_cuts_a_torn_line(tmp_path, study) -> None:
    runs = study.runs("system")
    path, _, design = written(tmp_path, study, [row(r) for r in runs])
    data = path.read_bytes()
    path.write_bytes(data.replace(b"completed", b"bogus", 1) + b"bd2345aa95274617,1,0.0,1,compl")
    table = Table(path, columns_of(study), True, design)
    assert table.found.reasons() == {"unknown status": 1, "torn": 1}
    assert table.finished() == {r.run_id for r in runs[1:]}
    table.append(row(runs[0]))
    table.close([r.run_id for r in runs])
    assert path.read_bytes() == data  # the rows as they were, the torn line gone
    aside = (tmp_path / SET_ASIDE).read_bytes()
    assert b"line 2: unknown status: 'bogus'" in aside and b",bogus," in aside
    assert aside.endswith(b"bd2345aa95274617,1,0.0,1,compl\n")


def test_a_damaged_run_id_is_set_aside_not_taken_for_another_study(tmp_path, study) -> None:
    """A run id with a wrong digit (or two) of the design's run at the row's index is
    damage: that row is set aside and run again, the table resumed."""
    runs = study.runs("system")
    path, _, design = written(tmp_path, study, [row(r) for r in runs])
    data = path.read_bytes()
    typo = runs[1].run_id[:5] + ("0" if runs[1].run_id[5] != "0" else "1") + runs[1].run_id[6:]
    path.write_bytes(data.replace(runs[1].run_id.encode(), typo.encode()))
    table = Table(path, columns_of(study), True, design)
    assert table.found.set_aside[0][:2] == (3, f"bad run id: {typo} for run 1, whose id is "
                                               f"{runs[1].run_id}")
    assert table.finished() == {r.run_id for r in runs} - {runs[1].run_id}
    table.append(row(runs[1]))
    table.close([r.run_id for r in runs])
    assert path.read_bytes() == data


def test_rows_of_another_design_are_refused_and_the_table_left_alone(tmp_path, study) -> None:
    path, _, _ = written(tmp_path, study, [row(r) for r in study.runs("system")])
    before = path.read_bytes()
    other = {r.run_id: r for r in study.runs("another system")}
    with pytest.raises(StudyError, match="holds 4 run.s. of another study .run id [0-9a-f]{16} "
                                         "is not in this design"):
        Table(path, columns_of(study), True, other)
    assert path.read_bytes() == before and not (tmp_path / SET_ASIDE).exists()


@pytest.mark.parametrize("content, fresh", [(b"", True), (b"run_id,index,pla", True),
                                             (b"run_id,index,other\r\n", False)])
def test_an_empty_or_torn_header_starts_anew_another_is_refused(tmp_path, study, content,
                                                                  fresh) -> None:
    path = tmp_path / "runs.csv"
    path.write_bytes(content)
    design = {r.run_id: r for r in study.runs("system")}
    if not fresh:
        with pytest.raises(StudyError, match=r"has other columns than this study \(run_id, "
                                             r"index, other\)"):
            Table(path, columns_of(study), True, design)
        return
    Table(path, columns_of(study), True, design).close([])
    assert path.read_text().splitlines() == [",".join(columns_of(study))]


@pytest.mark.parametrize("damage", [
    lambda data: b"\x00" * data.index(b"\r\n") + data[data.index(b"\r\n"):],  # NULs
    lambda data: b"run_id,ind\xff\xfex" + data[data.index(b"\r\n"):],  # not UTF-8
    lambda data: b"\x00" * len(data),  # all of it: delayed allocation after a power loss
])
def test_a_damaged_header_is_set_aside_and_the_rows_read_with_this_studys_columns(
        tmp_path, study, damage) -> None:
    runs = study.runs("system")
    path, _, design = written(tmp_path, study, [row(r) for r in runs])
    data = path.read_bytes()
    path.write_bytes(damage(data))
    table = Table(path, columns_of(study), True, design)
    assert [why.split(":")[0] for _, why, _ in table.found.set_aside] == ["damaged header"]
    lost = set() if b"\r\n" in damage(data) else {r.run_id for r in runs}
    assert table.finished() == {r.run_id for r in runs} - lost
    for r in runs:
        if r.run_id in lost:
            table.append(row(r))
    table.close([r.run_id for r in runs])
    assert path.read_bytes() == data
    assert damage(data).split(b"\r\n")[0] in (tmp_path / SET_ASIDE).read_bytes()


def test_a_record_is_set_aside_once_when_the_rewrite_after_it_fails(tmp_path, study,
                                                                    monkeypatch) -> None:
    """The table's rewrite fails (a full disk) after its damaged rows were set aside: the
    next --resume finds them again, and does not set them aside a second time."""
    runs = study.runs("system")
    path, _, design = written(tmp_path, study, [row(r) for r in runs])
    path.write_bytes(path.read_bytes().replace(b"completed", b"bogus", 2) + b"garbage")
    real = sweeping._replace_whole

    def full(*args) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(sweeping, "_replace_whole", full)
    with pytest.raises(OSError, match="No space left"):
        Table(path, columns_of(study), True, design)
    monkeypatch.setattr(sweeping, "_replace_whole", real)
    table = Table(path, columns_of(study), True, design)
    assert table.found.reasons() == {"unknown status": 2, "torn": 1}
    aside = (tmp_path / SET_ASIDE).read_bytes().splitlines()
    assert [line.split(b": ", 1)[1] for line in aside if line.startswith(b"# ")] == [
        b"unknown status: 'bogus'", b"unknown status: 'bogus'",
        b"torn: 1 of 9 cells"]
    assert len(aside) == 6 and aside[-1] == b"garbage"


def test_a_row_that_cannot_be_written_whole_is_cut_back(tmp_path, study, monkeypatch) -> None:
    """A full disk in the middle of a row (simulated: os.write takes half, then ENOSPC)."""
    runs = study.runs("system")
    design = {r.run_id: r for r in runs}
    table = Table(tmp_path / "runs.csv", columns_of(study), False, design)
    table.append(row(runs[0]))
    before = (tmp_path / "runs.csv").read_bytes()
    real = os.write

    def full(fd: int, data) -> int:
        if fd == table.fd:
            real(fd, bytes(data[:len(data) // 2]))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd, data)
    monkeypatch.setattr(sweeping.os, "write", full)
    with pytest.raises(OSError, match="No space left"):
        table.append(row(runs[1]))
    assert (tmp_path / "runs.csv").read_bytes() == before
    monkeypatch.setattr(sweeping.os, "write", real)
    table.append(row(runs[2]))
    found = check_table((tmp_path / "runs.csv").read_bytes(), columns_of(study), design)
    assert not found.set_aside and set(found.rows) == {runs[0].run_id, runs[2].run_id}


def test_a_row_that_fails_is_cut_back_to_the_file_as_it_is_not_as_it_was(
        tmp_path, study, monkeypatch) -> None:
    """What reached the file since the table was opened is not cut with the failed row."""
    runs = study.runs("system")
    table = Table(tmp_path / "runs.csv", columns_of(study), False,
                  {r.run_id: r for r in runs})
    with open(tmp_path / "runs.csv", "ab") as f:
        f.write(table._line(row(runs[0])))
    before = (tmp_path / "runs.csv").read_bytes()

    def full(fd: int, data) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(sweeping.os, "write", full)
    with pytest.raises(OSError, match="No space left"):
        table.append(row(runs[1]))
    assert (tmp_path / "runs.csv").read_bytes() == before


# ----- checks before the first run, against the model descriptions -----
@pytest.fixture(scope="module")
def system(product_system):
    return bundle(load_system())


@pytest.mark.parametrize("lines, match", [
    ('[factors]\n"plant.nothing" = [1.0]', "factor plant.nothing: plant has no variable 'nothing'"),
    ('[factors]\n"plunt.k_theta" = [1.0]', "the system has no component 'plunt' .components: "
                                           "plant, controller"),
    ('[factors]\n"plant.z" = [0.001]', "plant.z is an output; only parameters and inputs"),
    ('[factors]\n"plant.k_theta" = ["0.16"]', "'0.16' is not a Real value .a number, without"),
    ('[factors]\n"plant.magnet_model" = [0, 0.5]', "0.5 is not one of its choices 0 = linear, "
                                                  "1 = nonlinear"),
    ('[factors]\n"plant.magnet_model" = ["linear", "nonlinar"]',
     "'nonlinar' is not one of its choices"),
    ('[factors]\n"plant.magnet_model" = [true]', "True is not one of its choices"),
    ('[factors]\n"plant.k_theta" = [true, false]', "true is not a Real value"),
    ('[factors]\n"plant.payload_mass" = [0.0, -5.0]', "-5.0 is below its minimum 0 kg"),
    ('[factors]\n"plant.magnet_model" = { range = [0, 2], num = 3 }',
     "2.0 is not one of its choices"),
    ('[parameters]\n"plant.gravity" = "9.81"\n[factors]\n"plant.k_theta" = [0.16]',
     "parameter plant.gravity: '9.81' is not a Real value"),
    ('stop_time = 0.3\nstep = 0.0007\n[factors]\n"plant.k_theta" = [0.16]',
     "step 0.0007 s does not divide the run from 0.0 s to 0.3 s"),
    ('[parameters]\n"controller.Ts" = 0.0015\n[factors]\n"plant.k_theta" = [0.16]',
     r"controller.Ts = 0.0015 s is not a whole multiple of the communication step 0.001 s"),
    ('[factors]\n"controller.Ts" = [0.002, 0.0025]', r"controller.Ts = 0.0025 s is not a whole"),
    ('step = 0.002\n[factors]\n"plant.k_theta" = [0.16]',  # the controller's 1 ms start value
     r"controller.Ts = 0.001 s is not a whole multiple of the communication step 0.002 s"),
    ('design = "lhs"\nsamples = 2\n[factors]\n"plant.magnet_model" = { distribution = '
     '"uniform", low = 0.0, high = 1.0 }', "a uniform distribution draws Real values, and "
                                           "plant.magnet_model is an Integer"),
    ('design = "random"\nsamples = 200\n[factors]\n"plant.k_theta" = { distribution = '
     '"normal", mean = 0.01, std = 0.01 }', r"-0.0\d+ is below its minimum 0"),
])
def test_settings_that_every_run_would_refuse_stop_before_any(tmp_path, system, lines,
                                                              match) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('scenario = "z-step"\n' + lines + '\n[metrics]\nm = { metric = "min_gap" }\n')
    study = load_study(path)
    with pytest.raises(StudyError, match="bad.toml: .*" + match):
        check_study(system, study, study.runs(system.digest))


def test_the_shipped_studies_pass_the_checks(system) -> None:
    from cosim.study import list_studies

    for name, _ in list_studies():
        study = load_study(name)
        check_study(system, study, study.runs(system.digest))


@pytest.mark.parametrize("rewritten", ["runs.csv", "study.json"])
def test_a_file_rewritten_is_on_the_disk_before_it_replaces_the_old_one(
        tmp_path, study, monkeypatch, rewritten) -> None:
    """The temporary file is flushed (fsync) before os.replace puts it in place, the folder
    after; its name is its own: another sweep's temporary file is left alone."""
    events: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(source, target) -> None:
        events.append(("replace", str(source)))
        real_replace(source, target)
    others = {tmp_path / f".{rewritten}.tmp": b"another sweep's"}
    for path, data in others.items():
        path.write_bytes(data)
    monkeypatch.setattr(sweeping.os, "fsync", fsync)
    monkeypatch.setattr(sweeping.os, "replace", replace)
    if rewritten == "runs.csv":
        written(tmp_path, study, [row(r) for r in study.runs("system")])
    else:
        sweeping._write_whole(tmp_path / rewritten, "{}")
    replaced = [k for k, (what, _) in enumerate(events) if what == "replace"]
    assert replaced and len(events) == 3 * len(replaced)
    for k in replaced:
        temporary = events[k][1]
        assert events[k - 1:k + 2] == [("fsync", temporary), ("replace", temporary),
                                       ("fsync", str(tmp_path))]
        assert Path(temporary).parent == tmp_path and Path(temporary).name.startswith(
            f".{rewritten}.") and not Path(temporary).exists()
    assert {p: p.read_bytes() for p in others} == others
