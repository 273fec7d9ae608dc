# tyre_node — every target does its own set-up: it creates .venv from the machine's python3
# and installs the pinned requirements (requirements.txt, the one place versions live).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

# DDS stays on loopback, and each run gets its own domain so parallel runs never cross-talk.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell $(PYTHON) -c "import random; print(random.randint(1, 100))")
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export MPLBACKEND := Agg

.PHONY: venv test lint demo bench clean eval

venv: $(STAMP)

$(STAMP): requirements.txt setup.py package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

# `make test` runs the whole suite (pytest.ini: testpaths = test); PYTEST_ARGS="test/test_x.py ..." runs those
# files only. pytest's exit status is make's: 1 = failures, 2 = a collection error (e.g. missing test
# data), 5 = no test collected; each fails the target.
test: $(STAMP)
	@echo "ROS_DOMAIN_ID=$$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=$$ROS_AUTOMATIC_DISCOVERY_RANGE"
	$(PY) -m pytest $(PYTEST_ARGS)

# ruff (pyflakes, pycodestyle, bugbear, imports, bandit security rules) and mypy; both configured in pyproject.toml
# A `# noqa` names its codes and says why after a dash (ruff has no rule for that): `# noqa: S603 - why`.
NOQA_WITHOUT_WHY := '\#\s*noqa(?!: [A-Z]+[0-9]+(, ?[A-Z]+[0-9]+)* (—|-|--) \S)'
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	@! git grep --untracked -nP $(NOQA_WITHOUT_WHY) -- '*.py' || { echo "a noqa above does not say why"; exit 1; }

demo: $(STAMP)
	$(VENV)/bin/tyre demo

# The fusion's generalisation suite (issue 16): 3 plants x 6 cross-validation folds, report in out/eval/eval.md
eval: $(STAMP)
	rm -rf out/eval/bags
	$(VENV)/bin/tyre eval --size full -o out/eval

bench: $(STAMP)
	$(PY) -m bench

clean:
	rm -rf $(VENV) build *.egg-info out

# Reliability (issue 8): the full-size runs that `make test` only samples.
.PHONY: fuzz soak faults-full

fuzz: $(STAMP)
	$(PY) tools/fuzz_node.py --messages 100000

# the issue's rate; `make soak SOAK_RATE=500` runs the 30 minutes at the rate this 2-core machine sustains
SOAK_RATE ?= 1000
soak: $(STAMP)
	$(PY) tools/soak.py --seconds 1800 --rate $(SOAK_RATE) --json out/soak.json

# The issue's full rate for the CI-length fault tests: `make test` runs kill -9 and the 60 s soak at
# 4 x 250 Hz (what the recording node sustains on the shared 2-core machine); this runs them at 4 x 1 kHz.
faults-full: $(STAMP)
	TYRE_FAULTS_RATE_HZ=1000 TYRE_SOAK_RATE_HZ=1000 $(PY) -m pytest test/test_faults_node.py test/test_soak.py -s $(PYTEST_ARGS)
