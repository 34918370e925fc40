# Targets are the README's commands. Each creates .venv and installs the project on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test realtime bench clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/teleop demo

# the suite, two test files at a time: the pure modules and the system ones (real processes,
# buses, links and files, judged on what a loaded host cannot change; tests/conftest.py)
test: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider -m "not realtime" -n 2 --dist loadfile

# the comparisons judged against the clock, one at a time, alone on the machine's cores: each
# figure beside its bound, and whether the host kept up enough for the run to be judged
# (tests/realtime_runs.py); non-zero when a judged comparison fails
realtime: $(STAMP)
	$(BIN)/python -m pytest -q -rs -p no:cacheprovider -m realtime

bench: $(STAMP)
	$(BIN)/teleop bench sim
	$(BIN)/teleop bench link

clean:
	rm -rf $(VENV) out build *.egg-info
