# Two commands do everything on a fresh Debian/Ubuntu machine:
#   make demo   installs what is missing and runs `hwdisplay demo` on the built-in scene
#   make test   installs what is missing (with the test tools), runs ruff and the whole suite (in parallel)
# and `make bench` prints the benchmark tables.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test

.PHONY: install demo test bench clean

install: $(STAMP)

$(STAMP): pyproject.toml scripts/system-packages.sh scripts/install-python.sh
	./scripts/system-packages.sh
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	./scripts/install-python.sh $(VENV) '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hwdisplay demo

$(TEST_STAMP): $(STAMP)
	./scripts/system-packages.sh test
	touch $(TEST_STAMP)

# one xdist worker more than there are cores: the tests that wait on real timers (keepalives, frame pacing, Ray's
# start) leave a core to the others (a full run on these 2 cores, warm: 3 workers 217 s, 2 workers 229-278 s)
WORKERS ?= $(shell echo $$(( $$(nproc) + 1 )))

test: $(TEST_STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/python -m pytest -n $(WORKERS) --dist worksteal

bench: $(STAMP)
	$(VENV)/bin/python -m benchmarks

clean:
	rm -rf $(VENV) hwdisplay-demo .pytest_cache
