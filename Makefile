# Two commands for a newcomer: `make demo` and `make test`. Both set everything up first.
SHELL := /bin/bash
VENV  ?= .venv
PY    := $(VENV)/bin/python
PIP   := $(VENV)/bin/pip
STAMP := $(VENV)/.installed

.PHONY: setup libusb demo test bench clean

setup: $(STAMP)

# Debian's libusb-1.0-0 is needed by Open3D at import time.
libusb:
	@ldconfig -p | grep -q libusb-1.0.so.0 || { \
	  echo "installing Debian's libusb-1.0-0 (needed by Open3D)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null; }

$(STAMP): pyproject.toml | libusb
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q --disable-pip-version-check -e '.[dev]'
	@touch $(STAMP)

demo: setup
	@echo "== the paper's method (slab centroid, pin range given) =="
	$(VENV)/bin/pinpose locate examples/scan.ply --method paper --pin-range 28:40 --truth examples/scan_truth.json
	@echo "== pinpose's robust method (rim circle, no pin range needed) =="
	$(VENV)/bin/pinpose locate examples/scan.ply --method robust --truth examples/scan_truth.json

test: setup
	$(PY) -m pytest

bench: setup
	$(PY) bench/locate_stages.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
