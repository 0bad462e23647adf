# The two set-up commands of a fresh machine are `make demo` and `make test`;
# both create .venv and install the project when needed.
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
SHARED ?= ../shared
STAMP  := $(VENV)/.installed

# Drake's models come from a local folder when ../shared has them (no network here).
ifneq ($(wildcard $(SHARED)/drake_models/package.xml),)
export SYNTELEOP_DRAKE_MODELS ?= $(abspath $(SHARED)/drake_models)
endif
export SYNTELEOP_SHARED ?= $(abspath $(SHARED))

BENCH_VENV ?= .venv-bench
BENCH_STAMP := $(BENCH_VENV)/.installed

.PHONY: install demo test lint format clean bench bench-venv mutation

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	$(PY) -m pip install --quiet --no-deps $$($(PY) -c "import tomllib; print(' '.join(tomllib.load(open('pyproject.toml','rb'))['tool']['synteleop']['install-no-deps']))")
	@echo "compiling the retargeter's numba kernel once (cached in synteleop/__pycache__)"
	$(PY) -m synteleop.vector_kernel
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/synteleop demo

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

# The full benchmark, with the dex-retargeting peer row, in a venv of its own
# (torch and dex-retargeting stay out of .venv and its `pip check`).
$(BENCH_STAMP): pyproject.toml
	test -x $(BENCH_VENV)/bin/python || $(PYTHON) -m venv $(BENCH_VENV)
	$(BENCH_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(BENCH_VENV)/bin/python -m pip install --quiet -e '.[bench]'
	$(BENCH_VENV)/bin/python -m pip install --quiet --no-deps $$($(BENCH_VENV)/bin/python -c "import tomllib; t = tomllib.load(open('pyproject.toml','rb'))['tool']['synteleop']; print(' '.join(t['install-no-deps'] + t['bench-no-deps']))")
	$(BENCH_VENV)/bin/python -m synteleop.vector_kernel
	touch $(BENCH_STAMP)

bench-venv: $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(BENCH_VENV)/bin/synteleop bench $(BENCH_ARGS)

# Mutation score of the core (allegro_map, synergies, hand_angles, filters, retarget_core) against
# its unit tests, with mutmut (the [mutation] extra; settings in pyproject's [tool.mutmut]). Not part of
# `make test`. A fresh run each time (mutants/ is recreated); fails below MUTATION_MIN percent killed.
MUTATION_STAMP := $(VENV)/.mutation-installed
MUTATION_JOBS ?= 2
MUTATION_MIN ?= 85

$(MUTATION_STAMP): $(STAMP) pyproject.toml
	$(PY) -m pip install --quiet -e '.[dev,mutation]'
	touch $(MUTATION_STAMP)

mutation: $(MUTATION_STAMP)
	rm -rf mutants
	mkdir -p out
	@echo "mutmut run --max-children $(MUTATION_JOBS) (progress in out/mutation-run.log)"
	$(VENV)/bin/mutmut run --max-children $(MUTATION_JOBS) > out/mutation-run.log 2>&1 \
		|| { tr '\r' '\n' < out/mutation-run.log | tail -n 40; exit 1; }
	tr '\r' '\n' < out/mutation-run.log | grep -v -e 'Generating mutants' -e 'Running' | grep . | tail -n 2
	$(PY) -m synteleop.tools.mutation_score --mutmut $(VENV)/bin/mutmut --min $(MUTATION_MIN)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

clean:
	rm -rf $(VENV) out build *.egg-info mutants
