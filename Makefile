# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# Both create .venv if it is missing and install the package (editable) with its dependencies.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export MPLBACKEND ?= Agg

.PHONY: demo test lint bench clean venv

venv: $(STAMP)

$(STAMP): setup.py requirements.txt requirements-dev.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -r requirements-dev.txt -e . 2>&1 | grep -v "^WARNING: Location" || true
	@$(PY) -c "import rclpy, rosbags, numpy, scipy, yaml, isolation_monitor" || { echo "install failed"; exit 1; }
	@touch $(STAMP)

demo: $(STAMP)
	$(PY) -m isolation_monitor.cli demo

test: $(STAMP)
	$(PY) -m ruff check isolation_monitor test benchmarks launch
	$(PY) -m mypy
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) build install log *.egg-info .pytest_cache .ruff_cache .mypy_cache
