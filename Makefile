# elastic_anim: `make test` and `make demo` work from a fresh clone (Python 3.11 + make).
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.requirements.stamp

.PHONY: venv build dist test demo bench clean

venv: $(STAMP)

# Recreated only when the pinned requirements change.
$(STAMP): requirements.txt requirements-dev.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check -q -r requirements-dev.txt
	touch $(STAMP)

build: venv            ## dist/elastic_anim-<version>-linux-x64.zip
	$(PY) tools/build_extension.py --platform linux-x64

dist: venv             ## the zips of all four platforms
	$(PY) tools/build_extension.py

test: venv build
	$(PY) -m pytest -q tests

demo: venv build       ## out/demo.blend and out/demo.png
	$(PY) tools/demo.py

bench: venv
	@for f in bench/*.py; do [ -e "$$f" ] || continue; echo "== $$f"; $(PY) "$$f" || exit 1; done

clean:
	rm -rf build dist out .pytest_cache
