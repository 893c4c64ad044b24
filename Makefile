# Set-up-and-go targets for a fresh machine (see README). All are idempotent.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.revqom-installed

.PHONY: setup test demo sweep bench clean-venv

setup: $(STAMP)

# Reinstalls when the package metadata changes. open3d (pulled by opencoodx) needs the
# Debian package libusb-1.0-0 to import: installed here when running as root.
$(STAMP): pyproject.toml setup.py
	@if [ "$$(id -u)" = "0" ] && ! dpkg -s libusb-1.0-0 >/dev/null 2>&1; then \
		echo "installing Debian package libusb-1.0-0"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0; \
	fi
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[opencoodx,dev]"
	@touch $(STAMP)

# The architecture contract (pyproject.toml [tool.importlinter], docs/architecture.md), then the tests.
test: $(STAMP)
	$(VENV)/bin/lint-imports
	$(PY) -m pytest

# The synthetic benchmark (revqom-demo): data, raw CoBEVT, ReVQom-S, Where2comm, no
# collaboration, evaluated into results/demo/. Resumable; see docs/results.md.
demo: $(STAMP)
	$(VENV)/bin/revqom-demo --out results/demo

# The K sweep, ablations and channel experiments on top of the demo's models (resumable).
sweep: demo
	$(VENV)/bin/revqom-sweep --out results/sweep --demo results/demo

bench: $(STAMP)
	$(PY) tools/benchmark_codec.py --json results/benchmark_codec.json

clean-venv:
	rm -rf $(VENV)
