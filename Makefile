# Two commands on a fresh clone with only Python 3.10+: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
INSTALLED := $(VENV)/.installed
#: what the FMUs, the system archive and the master's compiled step loop are built from
FMU_SOURCES := $(wildcard src/plant/*.py src/controller/*.py src/maglev_kernels/*.py \
	src/maglev_interface/*.py fmus/*.py) \
	$(wildcard fmus/native/*.[ch]) cosim/compiled_steps.py cosim/wiring.py cosim/system/SystemStructure.ssd
FMUS_BUILT := fmus/.built

SCENARIO ?= feed-2m

.PHONY: install fmus run test test-fast cleanroom lint docs bench fuzz exits clean

install: $(INSTALLED)

$(INSTALLED): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[plot,sweep,test,lint]'
	touch $@

# the FMUs are rebuilt only when their sources changed: both FMUs, the system archive
# fmus/MaglevConveyor.ssp, their copies in the product's system folder cosim/system/resources
# (an unpacked SSP) and the master's compiled step loop (about 2 minutes)
fmus: $(FMUS_BUILT)

$(FMUS_BUILT): $(INSTALLED) $(FMU_SOURCES)
	$(BIN)/maglev build-fmus --out fmus
	touch $@

run: $(INSTALLED) fmus
	$(BIN)/maglev run $(SCENARIO)

test: $(INSTALLED) fmus
	$(BIN)/python -m pytest

# the FMUs as a colleague meets them: built from the installed package in new environments
# of the oldest and the newest Python here, run where only their requirements are, from
# read-only folders; and two builds the same bytes (tests/cleanroom, about 10 minutes)
cleanroom: $(INSTALLED) fmus
	$(BIN)/python -m pytest -m cleanroom tests/cleanroom

# the unit tests: physics, control law, the master's parts, the docs (no FMU steps), with
# the kernels as plain Python (compiling them would take longer than the tests), on every
# core (pytest-xdist; worksteal: the longest tests do not end up queued behind each other)
test-fast: $(INSTALLED) fmus
	NUMBA_DISABLE_JIT=1 $(BIN)/python -m pytest -m "not slow" -n auto --dist worksteal

# ruff (pyflakes, pycodestyle, bugbear, complexity <= 12) everywhere; mypy on src/ and cosim/,
# then on fmus/ as the FMUs import it (its modules top-level, beside maglev_kernels)
FMU_MODULES = $(patsubst fmus/%.py,-m %,$(filter-out fmus/__init__.py,$(wildcard fmus/*.py)))
lint: $(INSTALLED)
	$(BIN)/ruff check src cosim fmus tests benchmarks
	$(BIN)/mypy
	MYPYPATH=fmus:src $(BIN)/mypy $(FMU_MODULES) -m maglev_kernels -m maglev_kernels.ahead

# rewrite the READMEs' generated blocks from the code (cosim/docs.py); the metrics table
# comes from the report's experiments, which rewrite report/ too (about half a minute)
docs: $(INSTALLED) fmus
	$(BIN)/python -m cosim.docs

# the hostile-host matrix: every Real input and parameter x nan/inf/-inf/+-1e300/-1 x
# before/during initialization and stepping, each case in its own process (not in CI)
fuzz: $(INSTALLED) fmus
	$(BIN)/python tests/fuzz/fuzz.py --jobs 2

# 500 process exits per FMU, half from fmpy, half from a C host (not in CI)
exits: $(INSTALLED) fmus
	$(BIN)/python tests/fmus/exits.py --n 500

# speed, accuracy and memory side by side with libcosim and simulate_ssp (not in CI)
bench: $(INSTALLED) fmus
	$(BIN)/python benchmarks/run.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache fmus/*.fmu fmus/*.ssp $(FMUS_BUILT) \
		cosim/system/resources cosim/__pycache__/compiled_steps_* results
