# Targets are the README's commands. Each creates .venv and installs the project on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
CORE := common/core
CARGO ?= cargo

.PHONY: demo test realtime bench clean cargo

# the control core is a Rust crate built by the install (maturin, release profile); it is
# rebuilt when its sources change
$(STAMP): pyproject.toml $(CORE)/Cargo.toml $(wildcard $(CORE)/src/*.rs) | cargo
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	@touch $(STAMP)

cargo:
	@command -v $(CARGO) >/dev/null || { echo "cargo not found: the control core (common/core) is Rust; install it with rustup (https://rustup.rs), then make again" >&2; exit 2; }

demo: $(STAMP)
	$(BIN)/teleop demo

# the suite, three test files at a time (a pair test waits on the clock while a pure one
# computes): the pure modules and the system ones (real processes, buses, links and files,
# judged on what a loaded host cannot change; tests/conftest.py)
test: $(STAMP)
	$(CARGO) test --quiet --manifest-path $(CORE)/Cargo.toml
	$(BIN)/python -m pytest -q -p no:cacheprovider -m "not realtime" -n 3 --dist loadfile --durations=15

# the comparisons judged against the clock, one at a time, alone on the machine's cores: each
# figure beside its bound, and whether the host kept up enough for the run to be judged
# (tests/realtime_runs.py); non-zero when a judged comparison fails
realtime: $(STAMP)
	$(BIN)/python -m pytest -q -rs -p no:cacheprovider -m realtime

bench: $(STAMP)
	$(BIN)/teleop bench sim
	$(BIN)/teleop bench link

clean:
	rm -rf $(VENV) out build *.egg-info $(CORE)/target common/_core.*.so
