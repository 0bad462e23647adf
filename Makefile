# The two set-up commands of a fresh machine are `make demo` and `make test`;
# both create .venv and install the project when needed.
# The supported Pythons (pyproject's requires-python), in order of preference. `make test` uses
# the first this machine runs, in .venv; `make test PYTHON=python3.12` picks one (a name on
# PATH, a pyenv version, or a path) and, if it is not that default, uses .venv-<version>.
SUPPORTED_PYTHONS := python3.11 python3.12
DEFAULT_PYTHON := $(shell .ci/find-python $(SUPPORTED_PYTHONS))
PYTHON ?= $(DEFAULT_PYTHON)
PYTHON_EXE := $(shell .ci/find-python $(PYTHON))
ifeq ($(PYTHON_EXE),)
$(error no Python found for PYTHON=$(PYTHON); supported: $(SUPPORTED_PYTHONS))
endif
PYTHON_VERSION := $(shell $(PYTHON_EXE) -c 'import sys; print("%d.%d" % sys.version_info[:2])')
VENV   ?= $(if $(filter $(PYTHON_EXE),$(DEFAULT_PYTHON)),.venv,.venv-$(PYTHON_VERSION))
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

.PHONY: install demo test wheel-check lint format clean bench bench-venv mutation lerobot-venv lerobot-check lerobot-reference

$(STAMP): pyproject.toml
	@if [ -x $(PY) ] && [ "$$($(PY) -c 'import sys; print("%d.%d" % sys.version_info[:2])')" != $(PYTHON_VERSION) ]; then \
		echo "$(VENV) holds another Python than $(PYTHON_VERSION): rebuilding it"; rm -rf $(VENV); fi
	test -x $(PY) || $(PYTHON_EXE) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,cluster]'
	$(PY) -m pip install --quiet --no-deps $$($(PY) -c "import tomllib; print(' '.join(tomllib.load(open('pyproject.toml','rb'))['tool']['synteleop']['install-no-deps']))")
	@echo "compiling the numba kernels once (retargeter, angles; cached in synteleop/__pycache__)"
	$(PY) -m synteleop.vector_kernel
	$(PY) -m synteleop.hand_kernel
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/synteleop demo

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

# The package works installed non-editable (.ci/run runs this after `make test`): builds the wheel, installs it
# into a fresh venv in a temporary folder and, from outside the checkout, runs `synteleop demo --help`,
# `synteleop up --dry-run` and one experiment trial (.ci/wheel-check; it prints each command and its seconds).
wheel-check:
	.ci/wheel-check $(PYTHON_EXE)

# The full benchmark, with the dex-retargeting peer row, in a venv of its own
# (torch and dex-retargeting stay out of .venv and its `pip check`).
$(BENCH_STAMP): pyproject.toml
	test -x $(BENCH_VENV)/bin/python || $(PYTHON_EXE) -m venv $(BENCH_VENV)
	$(BENCH_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(BENCH_VENV)/bin/python -m pip install --quiet -e '.[bench]'
	$(BENCH_VENV)/bin/python -m pip install --quiet --no-deps $$($(BENCH_VENV)/bin/python -c "import tomllib; t = tomllib.load(open('pyproject.toml','rb'))['tool']['synteleop']; print(' '.join(t['install-no-deps'] + t['bench-no-deps']))")
	$(BENCH_VENV)/bin/python -m synteleop.vector_kernel
	$(BENCH_VENV)/bin/python -m synteleop.hand_kernel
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

# `make lerobot-check [LEROBOT_PYTHON=python3.12]` (not part of `make test`): exports a fresh `synteleop demo`
# recording (lcm-logger, live processes) with the golden hand-only postures log, and the logs of a small
# experiment of the scripted top grasp through the published map (lifted with all DOF, not with 2
# synergies; through the calibrated map this trial is not lifted), then loads both with
# LeRobot itself (tools/lerobot_check.py) in a venv of its own per Python, with the newest LeRobot that
# installs there: 0.4.x is the last for Python 3.11, 0.5+ needs 3.12. LeRobot's torch comes from PyPI (a
# CUDA build of several GB: the CPU build on this disk is outside LeRobot 0.4.4's torch<2.11).
# `make lerobot-reference` rewrites tests/lerobot_reference with LeRobot 0.7.1's own writer (Python 3.12,
# whatever LEROBOT_PYTHON says: the exporter follows 0.7.1's schema; see tools/lerobot_reference.py).
LEROBOT_PYTHON ?= python3.11
LEROBOT_PYTHON_EXE := $(shell .ci/find-python $(LEROBOT_PYTHON) 2>/dev/null)
LEROBOT_TAG := $(shell $(LEROBOT_PYTHON_EXE) -c 'import sys; print("%d%d" % sys.version_info[:2])' 2>/dev/null)
LEROBOT_SPEC_311 := lerobot==0.4.4
LEROBOT_SPEC_312 := lerobot[dataset]==0.7.1
LEROBOT_SPEC ?= $(LEROBOT_SPEC_$(LEROBOT_TAG))
LEROBOT_VENV ?= .venv-lerobot$(LEROBOT_TAG)
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed
LEROBOT_OUT ?= out/lerobot-check
LEROBOT_EXPERIMENT := $(LEROBOT_OUT)/experiment-run
LEROBOT_DEMO := $(LEROBOT_OUT)/demo-run
LEROBOT_REFERENCE_PYTHON := python3.12
LEROBOT_REFERENCE_VENV := .venv-lerobot312

$(LEROBOT_STAMP):
	@test -n "$(LEROBOT_SPEC)" || { echo "no LeRobot release set for $(LEROBOT_PYTHON) (Python '$(LEROBOT_TAG)'): set LEROBOT_SPEC"; exit 1; }
	test -x $(LEROBOT_VENV)/bin/python || $(LEROBOT_PYTHON_EXE) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(LEROBOT_VENV)/bin/python -m pip install --quiet '$(LEROBOT_SPEC)'
	touch $@

lerobot-venv: $(LEROBOT_STAMP)

$(LEROBOT_EXPERIMENT)/results.csv: $(STAMP)
	rm -rf $(LEROBOT_EXPERIMENT)
	mkdir -p $(LEROBOT_OUT)
	$(VENV)/bin/synteleop experiment --operator top_grasp --map published --objects cube_mu0.8 --conditions all,2 --trials 1 --jobs 1 \
		--out $(LEROBOT_EXPERIMENT) > $(LEROBOT_EXPERIMENT).log 2>&1 || { tail -n 20 $(LEROBOT_EXPERIMENT).log; exit 1; }

$(LEROBOT_DEMO)/demo.lcmlog.00: $(STAMP)
	rm -rf $(LEROBOT_DEMO)
	$(VENV)/bin/synteleop demo --meshcat off --out $(LEROBOT_DEMO) > $(LEROBOT_DEMO).log 2>&1 \
		|| { tail -n 20 $(LEROBOT_DEMO).log; exit 1; }

lerobot-check: $(STAMP) $(LEROBOT_STAMP) $(LEROBOT_EXPERIMENT)/results.csv $(LEROBOT_DEMO)/demo.lcmlog.00
	rm -rf $(LEROBOT_OUT)/demo $(LEROBOT_OUT)/experiment
	$(VENV)/bin/synteleop export $(LEROBOT_DEMO)/demo.lcmlog.00 tests/golden/postures.lcmlog --out $(LEROBOT_OUT)/demo > /dev/null
	$(VENV)/bin/synteleop export $(LEROBOT_EXPERIMENT)/logs/*.lcmlog --out $(LEROBOT_OUT)/experiment > /dev/null
	$(LEROBOT_VENV)/bin/python tools/lerobot_check.py $(LEROBOT_OUT)/demo $(LEROBOT_OUT)/experiment

lerobot-reference: $(STAMP)
	$(MAKE) lerobot-venv LEROBOT_PYTHON=$(LEROBOT_REFERENCE_PYTHON) LEROBOT_VENV=$(LEROBOT_REFERENCE_VENV)
	mkdir -p out
	$(PY) tools/lerobot_reference.py frames --out out/lerobot-reference-frames.npz
	$(LEROBOT_REFERENCE_VENV)/bin/python tools/lerobot_reference.py write out/lerobot-reference-frames.npz --out tests/lerobot_reference

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

clean:
	rm -rf $(VENV) out build *.egg-info mutants
