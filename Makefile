# elastic_anim: `make test` and `make demo` work from a fresh clone (Python 3.11 + make).
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.requirements.stamp
VENV42 := .venv42
PY42 := $(VENV42)/bin/python
STAMP42 := $(VENV42)/.requirements.stamp

.PHONY: venv venv42 build dist test test-engine test-blender test-lts demo bench clean

venv: $(STAMP)
venv42: $(STAMP42)

# Recreated only when the pinned requirements change.
$(STAMP): requirements.txt requirements-dev.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check -q -r requirements-dev.txt
	touch $(STAMP)

# Blender 4.2 LTS (bpy 4.2.23) for the LTS run of the Blender tests.
$(STAMP42): requirements.txt requirements-bpy42.txt
	$(PYTHON) -m venv $(VENV42)
	$(PY42) -m pip install --disable-pip-version-check -q -r requirements-bpy42.txt
	touch $(STAMP42)

build: venv            ## dist/elastic_anim-<version>-linux-x64.zip
	$(PY) tools/build_extension.py --platform linux-x64

dist: venv             ## the zips of all four platforms
	$(PY) tools/build_extension.py

# Everything on Blender 5.0, then the Blender tests again on 4.2 LTS (same installed zip).
test: venv venv42 build
	$(PY) -m pytest -q tests
	$(PY42) -m pytest -q tests/blender

test-engine: venv
	$(PY) -m pytest -q tests/engine

test-blender: venv build
	$(PY) -m pytest -q tests/blender

test-lts: venv42 build
	$(PY42) -m pytest -q tests/blender

demo: venv build       ## out/demo.blend and out/demo.png
	$(PY) tools/demo.py

bench: venv
	@for f in bench/*.py; do [ -e "$$f" ] || continue; echo "== $$f"; $(PY) "$$f" || exit 1; done

clean:
	rm -rf build dist out .pytest_cache
