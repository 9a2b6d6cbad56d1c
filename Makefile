# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# Both create .venv if it is missing and install the package (editable) with its dependencies, at the versions
# pinned in constraints-dev.txt (known to pass the suite together); `make refresh-pins` moves those pins.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
PINS   := constraints-dev.txt
# refresh-pins' scratch environment (never the working .venv)
PINVENV := .venv-pins
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export MPLBACKEND ?= Agg

.PHONY: demo test test-fast lint bench clean venv refresh-pins

venv: $(STAMP)

$(STAMP): setup.py requirements.txt requirements-dev.txt $(PINS)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -r requirements-dev.txt -c $(PINS) -e . 2>&1 | grep -v "^WARNING: Location" || true
	@$(PY) -c "import rclpy, rosbags, numpy, scipy, yaml, isolation_monitor" || { echo "install failed"; exit 1; }
	@touch $(STAMP)

demo: $(STAMP)
	$(PY) -m isolation_monitor.cli demo

lint: $(STAMP)
	$(PY) -m ruff check isolation_monitor test benchmarks launch
	$(PY) -m mypy

# Everything: lint, types, the whole suite (DDS nodes and large bags included), on TEST_JOBS workers
# (pytest-xdist; each worker its own DDS domain, each test file on one worker so its fixtures are built once).
# One worker more than the cores, at most 8: the DDS tests spend much of their time waiting on discovery, timers
# and other processes, which a third worker fills (2 cores: pytest 518 s with 2 workers, 421 s with 3, one run).
TEST_JOBS ?= $(shell n=$$(nproc 2>/dev/null || echo 2); [ $$n -gt 7 ] && n=7; echo $$((n + 1)))
test: lint
	$(PY) -m pytest -n $(TEST_JOBS) --dist loadfile

# The quick loop: no DDS nodes (`ros`), no large bags or long runs (`slow`); see pytest.ini for the markers.
test-fast: $(STAMP)
	$(PY) -m pytest -n $(TEST_JOBS) --dist loadfile -m "not ros and not slow"

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

# Re-resolve the pins: a scratch venv from the ranges alone (requirements*.txt), the whole check in it (ruff, mypy,
# pytest), and only if that passes is constraints-dev.txt rewritten (review and commit the diff).
refresh-pins:
	rm -rf $(PINVENV)
	$(PYTHON) -m venv $(PINVENV)
	$(PINVENV)/bin/python -m pip install -q -r requirements-dev.txt -e . 2>&1 | grep -v "^WARNING: Location" || true
	$(PINVENV)/bin/python -m ruff check isolation_monitor test benchmarks launch
	$(PINVENV)/bin/python -m mypy --cache-dir $(PINVENV)/.mypy_cache
	$(PINVENV)/bin/python -m pytest -p no:cacheprovider -n $(TEST_JOBS) --dist loadfile
	{ grep '^#' $(PINS); $(PINVENV)/bin/python -m pip freeze --exclude-editable | grep -v '^#'; } \
		> $(PINS).new && mv $(PINS).new $(PINS)
	rm -rf $(PINVENV)
	@echo "constraints-dev.txt refreshed: review 'git diff $(PINS)', commit it; 'make test' then installs it"

clean:
	rm -rf $(VENV) $(PINVENV) build install log *.egg-info .pytest_cache .ruff_cache .mypy_cache
