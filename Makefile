# Targets are the README's commands. Each creates .venv and installs the project on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/teleop demo

# two at a time (a file per worker) the tests a loaded host cannot change, then the real-time
# ones (loops, buses and links against the clock) one at a time, alone on the machine's cores
# (tests/conftest.py says which are which); -rs: a real-time comparison skipped on a host that
# did not keep up says so, with its runs' figures (tests/realtime_runs.py)
test: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider -m "not realtime" -n 2 --dist loadfile
	$(BIN)/python -m pytest -q -rs -p no:cacheprovider -m realtime

bench: $(STAMP)
	$(BIN)/teleop bench sim
	$(BIN)/teleop bench link

clean:
	rm -rf $(VENV) out build *.egg-info
