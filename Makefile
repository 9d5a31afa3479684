# Two commands on a fresh clone with only Python 3.10+: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
INSTALLED := $(VENV)/.installed
PLANT_SOURCES := $(wildcard src/plant/*.py) fmus/MaglevPlant.py fmus/plant_native.py
CONTROLLER_SOURCES := $(wildcard src/controller/*.py) fmus/MaglevController.py \
	fmus/controller_native.py
STEP_LOOP_CACHE := cosim/__pycache__/compiled_steps.warm
FMU_TOOLS := $(wildcard src/maglev_kernels/*.py) fmus/build_fmu.py fmus/maglev_boot.py fmus/maglev_fmi.py fmus/fmu_state.py fmus/native_memory.py fmus/native/fmi2_python.c

SCENARIO ?= feed-2m

.PHONY: install fmus run test test-fast lint docs bench fuzz exits clean

install: $(INSTALLED)

$(INSTALLED): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,lint]'
	touch $@

# an FMU is rebuilt only when its sources changed
fmus: fmus/MaglevPlant.fmu fmus/MaglevController.fmu $(STEP_LOOP_CACHE)

# the compiled step loop (cosim/compiled_steps.py) in numba's cache beside it, compiled
# here rather than in the first long run (about 1.5 s), and ahead of time (about 7 s)
$(STEP_LOOP_CACHE): $(INSTALLED) cosim/compiled_steps.py
	$(BIN)/python -c "from cosim.compiled_steps import warm_up; warm_up()"
	touch $@

# the system folder cosim/system holds copies under resources/ (an unpacked SSP)
fmus/MaglevPlant.fmu: $(INSTALLED) $(PLANT_SOURCES) $(FMU_TOOLS)
	$(BIN)/python fmus/build_fmu.py MaglevPlant
	mkdir -p cosim/system/resources && cp $@ cosim/system/resources/

fmus/MaglevController.fmu: $(INSTALLED) $(CONTROLLER_SOURCES) $(FMU_TOOLS)
	$(BIN)/python fmus/build_fmu.py MaglevController
	mkdir -p cosim/system/resources && cp $@ cosim/system/resources/

run: $(INSTALLED) fmus
	$(BIN)/maglev run $(SCENARIO)

test: $(INSTALLED) fmus
	$(BIN)/python -m pytest

# the unit tests: physics, control law, the master's parts, the docs (no FMU steps)
test-fast: $(INSTALLED) fmus
	$(BIN)/python -m pytest -m "not slow"

# ruff (pyflakes, pycodestyle, bugbear, complexity <= 12) everywhere; mypy on src/ and cosim/
lint: $(INSTALLED)
	$(BIN)/ruff check src cosim fmus tests benchmarks
	$(BIN)/mypy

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
	rm -rf $(VENV) build *.egg-info .pytest_cache fmus/*.fmu cosim/system/resources results
