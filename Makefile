# balbot: `make report` and `make test` do all set-up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install test test-fast fuzz mutate report report-check bench lint clean toolchains firmware-bench \
        evidence

# cross-compilers and the AVR simulator for the firmware tests (Debian packages),
# the Arduino AVR core (arduino-core-avr: the Arduino example is built against it) and
# libsimavr's headers (libsimavr-dev: the firmware-in-the-loop harness, verify --engine simavr)
FW_TOOLS := avr-gcc avr-g++ arm-none-eabi-gcc arm-none-eabi-g++ simavr gcc g++
FW_FILES := /usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h \
            /usr/include/simavr/sim_avr.h
FW_PKGS  := gcc-avr avr-libc gcc-arm-none-eabi libnewlib-arm-none-eabi simavr gcc g++ \
            arduino-core-avr libsimavr-dev

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m compileall -q balbot_cli >/dev/null
	touch $(STAMP)

# installs what is missing (as root), else says what to install; the tests skip nothing
toolchains:
	@missing=""; for t in $(FW_TOOLS); do command -v $$t >/dev/null 2>&1 || missing="$$missing $$t"; done; \
	for f in $(FW_FILES); do [ -f $$f ] || missing="$$missing $$f"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing firmware toolchains (missing:$$missing)"; \
	  if [ "$$(id -u)" = 0 ]; then \
	    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	      --no-install-recommends $(FW_PKGS) >/dev/null; } \
	    || { echo "apt-get install $(FW_PKGS) failed"; exit 1; }; \
	  else echo "run as root or: sudo apt-get install --no-install-recommends $(FW_PKGS)"; exit 1; fi; \
	fi

# two workers (CI has 2 cores); a test file stays on one worker (its module fixtures are
# built once)
PYTEST_JOBS ?= 2
test: $(STAMP) toolchains
	$(BIN)/python -m pytest -n $(PYTEST_JOBS) --dist loadfile

# the inner loop: everything but the slow files (firmware in simavr, MuJoCo, the report; see
# tests/conftest.py), no toolchain check
test-fast: $(STAMP)
	$(BIN)/python -m pytest -n $(PYTEST_JOBS) --dist loadfile -m "not slow" -q

# a longer randomized campaign of the bad-input corpus (tests/test_fuzz_cli.py), not in
# `make test`: FUZZ_N mutated files from a random seed (printed; replay with FUZZ_SEED=S)
FUZZ_N    ?= 3000
FUZZ_SEED ?= $(shell od -An -N4 -tu4 /dev/urandom | tr -d ' ')
fuzz: $(STAMP)
	@seed=$(FUZZ_SEED); echo "fuzz: seed $$seed, $(FUZZ_N) random cases"; \
	set -x; BALBOT_FUZZ_SEED=$$seed BALBOT_FUZZ_RANDOM=$(FUZZ_N) $(BIN)/python -m pytest -q \
	  -p no:cacheprovider tests/test_fuzz_cli.py tests/test_fileio.py && \
	$(BIN)/python tools/fuzz.py --seconds $(FUZZ_SECONDS) --seed $$seed --jobs $(FUZZ_JOBS) \
	  $(if $(FUZZ_REPORT),--report $(FUZZ_REPORT))

# the campaign of tools/fuzz.py after the corpus: every command and option with hostile
# values for FUZZ_SECONDS, one seed for both (its clean fraction and defect classes printed;
# FUZZ_REPORT=FILE also writes them as JSON)
FUZZ_SECONDS ?= 120
FUZZ_JOBS    ?= 2
FUZZ_REPORT  ?=

# README "Ready to flash": the default floors against `balbot robust` on designs around both
# presets (EVIDENCE_RUNS sampled robots each; a few minutes), rewritten into README.md
EVIDENCE_RUNS ?= 400
evidence: $(STAMP)
	$(BIN)/python tools/requirements_evidence.py $(EVIDENCE_RUNS) --write

# cycles of one controller step on an ATmega32U4, counted in simavr
firmware-bench: $(STAMP) toolchains
	@rm -rf build/firmware-bench && mkdir -p build/firmware-bench
	@$(BIN)/balbot export-controller -o build/firmware-bench/lab 2>/dev/null
	@$(BIN)/balbot export-controller params/balboa_32u4.toml -o build/firmware-bench/balboa \
	  2>/dev/null
	@$(BIN)/python tools/firmware.py bench build/firmware-bench/lab build/firmware-bench/balboa

# mutation testing (mutmut) of plant.py, design.py and estimators.py against the numeric
# tests, stopped after MUTATE_SECONDS; not in `make test`.  Survivors: `mutmut results`,
# one diff: `mutmut show NAME`.
MUTATE_SECONDS ?= 300
mutate: $(STAMP)
	rm -rf mutants
	-timeout --signal=INT $(MUTATE_SECONDS) $(BIN)/mutmut run --max-children 2
	$(BIN)/mutmut results

report: $(STAMP)
	$(BIN)/balbot report

# render the report in headless Chromium (Debian: apt-get install chromium) and screenshot it
report-check: report
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && apt-get update -qq \
	  && apt-get install -y -qq chromium >/dev/null; } \
	  || { echo "report-check needs Debian's chromium package (apt-get install chromium)"; exit 1; }
	$(BIN)/python tools/report_check.py reports/lab-robot

# byte-compiled first: an editable install is not, and with PYTHONDONTWRITEBYTECODE set (as on
# this machine) every command would compile balbot's ~40 modules again (~65 ms)
bench: $(STAMP)
	@$(BIN)/python -m compileall -q balbot_cli >/dev/null
	$(BIN)/python bench/run.py

lint: $(STAMP)
	$(BIN)/ruff check balbot_cli tests bench tools
	$(BIN)/mypy

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache .mypy_cache .benchmarks
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
