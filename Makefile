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

.PHONY: install demo test lint format clean bench bench-venv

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

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

clean:
	rm -rf $(VENV) out build *.egg-info
