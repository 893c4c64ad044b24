# Set-up-and-go targets for a fresh machine (see README). All are idempotent.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.revqom-installed

.PHONY: setup test test-opencood-main demo sweep zoo bench clean-venv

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
	$(PY) -m pip install -q -e ".[opencoodx,sim,dev]" spconv==2.3.8
	@touch $(STAMP)

# The architecture contract (pyproject.toml [tool.importlinter], docs/architecture.md), then the tests.
test: $(STAMP)
	$(VENV)/bin/lint-imports
	$(PY) -m pytest

# The opt-in suite against OpenCOOD main (never in CI: its license forbids redistributing
# it). REVQOM_OPENCOOD_SRC is a folder with OpenCOOD main's git source, outside this
# repository. The venv is built with the install steps of docs/opencood.md ("OpenCOOD
# main"); OPENCOOD_MAIN_TORCH is a torch + torchvision pair that import together.
MAIN_VENV ?= .venv-opencood-main
MAIN_PY := $(MAIN_VENV)/bin/python
OPENCOOD_MAIN_TORCH ?= torch==2.14.1 torchvision==0.29.1
test-opencood-main:
	@test -n "$(REVQOM_OPENCOOD_SRC)" || { echo "set REVQOM_OPENCOOD_SRC=/path/to/OpenCOOD (OpenCOOD main's source)"; exit 2; }
	@test -x $(MAIN_PY) || $(PYTHON) -m venv $(MAIN_VENV)
	$(MAIN_PY) -m pip install -q $(OPENCOOD_MAIN_TORCH)
	$(MAIN_PY) -m pip install -q -e ".[dev,sim]"
	$(MAIN_PY) -m pip install -q -e "$(REVQOM_OPENCOOD_SRC)" --no-deps
	$(MAIN_PY) -m pip install -q spconv==2.3.8 cython einops timm easydict scipy "shapely>=2.0.2" opencv-python-headless
	cd "$(REVQOM_OPENCOOD_SRC)" && $(abspath $(MAIN_PY)) opencood/utils/setup.py build_ext --inplace
	REVQOM_OPENCOOD_SRC="$(REVQOM_OPENCOOD_SRC)" $(MAIN_PY) -m pytest -p no:cacheprovider tests/test_opencood_main.py tests/test_main_parameter_names.py

# The synthetic benchmark (revqom-demo): data, raw CoBEVT, ReVQom-S, Where2comm, no
# collaboration, evaluated into results/demo/. Resumable; see docs/results.md.
demo: $(STAMP)
	$(VENV)/bin/revqom-demo --out results/demo

# The model zoo from nothing (resumable): the zoo data (about 9 minutes on 2 cores), every
# model of revqom_plugin/experiments/zoo.py trained (raw CoBEVT one epoch, about 1.5 hours; its
# base for the fine-tunes, 300 decaying steps, 17 minutes; 11 fine-tunes of 100 decaying steps,
# about 5 minutes each; Where2comm and 2 autoencoders of 400 constant-rate steps and 31
# fine-tunes of 400 decaying steps, 12-20 minutes each; 5 of 800 steps, about 30-40 minutes
# each; V2X-ViT made the same way, one epoch about 50 minutes, its base and three fine-tunes;
# Where2comm made the same way, one epoch about 25 minutes, its base and one fine-tune;
# 10 codecs of 800 steps trained against a frozen network, about 11-18 minutes each; 8 of 200
# steps (the second stage and its control), about 5 minutes each;
# zoo/*/recipe.yaml has the measured times), evaluated on the test split (184 evaluations,
# about 2-5 minutes each), the learned context model fitted to and measured on the codes of 3
# models (about 30 minutes each) and evaluated network-coded under 3 budgets each (about 6
# minutes an evaluation), copied into zoo/: about 34 hours on 2 cores.
zoo: $(STAMP)
	$(VENV)/bin/revqom-make-data --preset zoo --out data/synthetic_zoo
	$(VENV)/bin/revqom-zoo --data data/synthetic_zoo --runs runs/zoo --zoo zoo

# The K sweep, ablations and channel experiments on top of the demo's models (resumable).
sweep: demo
	$(VENV)/bin/revqom-sweep --out results/sweep --demo results/demo

# The codec against vector-quantize-pytorch; with DATA=<an OPV2V-layout folder> also what the
# codec adds to a training step of CoBEVT (revqom-bench-step).
bench: $(STAMP)
	$(VENV)/bin/revqom-bench-codec --json results/benchmark_codec.json
	$(if $(DATA),$(VENV)/bin/revqom-bench-step --data $(DATA) --json results/benchmark_step.json)

clean-venv:
	rm -rf $(VENV)
