# balbot: `make report` and `make test` do all set-up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# two stamps: the runtime (`make report`, `make install`: balbot and its dependencies) and the
# dev extra on top (`make test`, lint, bench, fuzz, mutate: pytest, MuJoCo, sympy, mutmut...)
STAMP  := $(VENV)/.installed
DEV_STAMP := $(VENV)/.installed-dev

.PHONY: install test test-fast test-durations fuzz mutate report report-check bench lint clean toolchains firmware-bench \
        evidence

# cross-compilers and the AVR simulator for the firmware tests (Debian packages),
# the Arduino AVR core (arduino-core-avr: the Arduino example is built against it) and
# libsimavr's headers (libsimavr-dev: the firmware-in-the-loop harness, verify --engine simavr)
# and Chromium (chromium: the browser tests of balbot tune and make report-check)
FW_TOOLS := avr-gcc avr-g++ arm-none-eabi-gcc arm-none-eabi-g++ simavr gcc g++ chromium
FW_FILES := /usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h \
            /usr/include/simavr/sim_avr.h
FW_PKGS  := gcc-avr avr-libc gcc-arm-none-eabi libnewlib-arm-none-eabi simavr gcc g++ \
            arduino-core-avr libsimavr-dev chromium

install: $(STAMP)

# pip byte-compiles what it installs; compileall again (a no-op then; a package's deliberately
# broken test files do not stop it) so that a venv whose
# caches were removed does not compile scipy, matplotlib or sympy in every test process
# (PYTHONDONTWRITEBYTECODE=1, as on this machine, means nothing rewrites them)
SITE = $$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	$(BIN)/python -m compileall -q balbot_cli >/dev/null
	-@$(BIN)/python -m compileall -q -j 0 $(SITE) >/dev/null 2>&1
	touch $(STAMP)

$(DEV_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	-@$(BIN)/python -m compileall -q -j 0 $(SITE) >/dev/null 2>&1
	touch $(DEV_STAMP)

# installs what is missing (as root), else says what to install and fails.  As a
# prerequisite of `make test` (TOOLCHAINS_OPTIONAL) a non-root user, or a root one whose
# apt-get fails, is told what is missing and the run goes on: the tests that need a missing
# tool skip, each naming it (tests/conftest.py); in CI (CI set) it fails as before.
TOOLCHAINS_OPTIONAL ?=
toolchains:
	@missing=""; for t in $(FW_TOOLS); do command -v $$t >/dev/null 2>&1 || missing="$$missing $$t"; done; \
	for f in $(FW_FILES); do [ -f $$f ] || missing="$$missing $$f"; done; \
	[ -z "$$missing" ] && exit 0; \
	soft="$(TOOLCHAINS_OPTIONAL)"; [ -n "$$CI" ] && soft=""; \
	hint="install: make toolchains (as root), or sudo apt-get install --no-install-recommends $(FW_PKGS)"; \
	if [ "$$(id -u)" = 0 ]; then \
	  echo "installing firmware toolchains (missing:$$missing)"; \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	    --no-install-recommends $(FW_PKGS) >/dev/null; } && exit 0; \
	  echo "apt-get install $(FW_PKGS) failed"; \
	fi; \
	if [ -n "$$soft" ]; then \
	  echo "toolchains: missing$$missing; the firmware, simavr and Arduino tests skip ($$hint)"; \
	else echo "toolchains: missing$$missing ($$hint)"; exit 1; fi

# two workers (CI has 2 cores); a test file stays on one worker (its module fixtures are
# built once); the files in the order of tests/conftest.py's LONGEST_FIRST, not xdist's
# (by test count), so that both workers finish together
PYTEST_JOBS ?= 2
XDIST := -n $(PYTEST_JOBS) --dist loadfile --no-loadscope-reorder
# pytest keeps its assertion-rewritten test modules as bytecode (tests/__pycache__, ignored
# by git) unless PYTHONDONTWRITEBYTECODE is set, as on this machine: without the cache every
# worker rewrites every test file at collection (~15 s of each run)
PYTEST := env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest
test: TOOLCHAINS_OPTIONAL = 1
test: $(DEV_STAMP) toolchains
	$(PYTEST) $(XDIST)

# the inner loop: everything but the slow files (firmware in simavr, MuJoCo, the report; see
# tests/conftest.py) and the tests measured at 0.1 s or more (tests/slow_tests.txt), no
# toolchain check
test-fast: $(DEV_STAMP)
	$(PYTEST) $(XDIST) -m "not slow" -q

# measure the suite again and rewrite tests/slow_tests.txt (tools/slow_tests.py): the whole
# suite, then test-fast merged in (a module fixture whose first user left the fast set is
# paid by the next)
test-durations: $(DEV_STAMP)
	@rm -f build/durations.txt build/durations-fast.txt && mkdir -p build
	-$(PYTEST) $(XDIST) -q --durations=0 > build/durations.txt
	$(BIN)/python tools/slow_tests.py build/durations.txt
	-$(PYTEST) $(XDIST) -q -m "not slow" --durations=0 > build/durations-fast.txt
	$(BIN)/python tools/slow_tests.py build/durations-fast.txt --merge

# a longer randomized campaign of the bad-input corpus (tests/test_fuzz_cli.py), not in
# `make test`: FUZZ_N mutated files from a random seed (printed; replay with FUZZ_SEED=S)
FUZZ_N    ?= 3000
FUZZ_SEED ?= $(shell od -An -N4 -tu4 /dev/urandom | tr -d ' ')
fuzz: $(DEV_STAMP)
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

# mutation testing (mutmut) of the modules in pyproject's [tool.mutmut] only_mutate against
# the numeric tests, stopped after MUTATE_SECONDS; not in `make test`.  Survivors:
# `mutmut results`, one diff: `mutmut show NAME` (a run of 300 s checks a part of them).
MUTATE_SECONDS ?= 300
mutate: $(DEV_STAMP)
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
bench: $(DEV_STAMP)
	@$(BIN)/python -m compileall -q balbot_cli >/dev/null
	$(BIN)/python bench/run.py

lint: $(DEV_STAMP)
	$(BIN)/ruff check balbot_cli tests bench tools
	$(BIN)/mypy

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache .mypy_cache .benchmarks
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
