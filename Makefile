# elastic_anim: `make test` and `make demo` work from a fresh clone (make + Python 3.11 and 3.13;
# a pyenv install of them is found off PATH too, see tools/find_python.sh).
#
# One venv per Blender of the test matrix, each from its requirements-bpy*.txt:
#   .venv        Python 3.11, bpy 5.0.1  (also engine tests on 3.11, zip builds, demo, bench)
#   .venv-bpy42  Python 3.11, bpy 4.2.23 (the floor: blender_version_min)
#   .venv-bpy45  Python 3.11, bpy 4.5.x  (LTS)
#   .venv-bpy52  Python 3.13, bpy 5.2.x  (LTS)
#   .venv-bpy53  Python 3.13, bpy 5.3.x  (current; also engine tests on 3.13)
# A venv is rebuilt from scratch when its requirements change (the stamp is older).

VENV := .venv
PY := $(VENV)/bin/python
PY313 := .venv-bpy53/bin/python
BPY_VENVS := .venv-bpy42 .venv-bpy45 .venv .venv-bpy52 .venv-bpy53
STAMP := .requirements.stamp
RUNTIME_REQS := requirements.txt requirements-dev.txt
# the engine's own warnings are errors; none from third-party code shows up today
ENGINE_PYTEST := -W error::DeprecationWarning -m pytest -q tests --ignore=tests/blender --ignore=tests/gui
GUI_PYTEST := -m pytest -q tests/gui
BLENDER_PYTEST := -m pytest -q tests/blender

.PHONY: venv venvs build dist test test-engine test-engine-311 test-engine-313 test-blender \
        test-matrix test-gui no-gui test-lts $(addprefix test-blender-,42 45 50 52 53) lint demo bench clean

# $(1) venv folder, $(2) Python version, $(3) requirements file
define venv_rule
$(1)/$(STAMP): $(3) $(RUNTIME_REQS)
	tools/make_venv.sh $(1) $(2) $(3)
	touch $$@
endef
$(eval $(call venv_rule,.venv,3.11,requirements-bpy50.txt))
$(eval $(call venv_rule,.venv-bpy42,3.11,requirements-bpy42.txt))
$(eval $(call venv_rule,.venv-bpy45,3.11,requirements-bpy45.txt))
$(eval $(call venv_rule,.venv-bpy52,3.13,requirements-bpy52.txt))
$(eval $(call venv_rule,.venv-bpy53,3.13,requirements-bpy53.txt))

venv: $(VENV)/$(STAMP)
venvs: $(addsuffix /$(STAMP),$(BPY_VENVS))

build: venv            ## dist/elastic_anim-<version>-linux-x64.zip (cp311 + cp313 wheels)
	$(PY) tools/build_extension.py --platform linux-x64

dist: venv             ## the zips of all four platforms
	$(PY) tools/build_extension.py

# Engine tests on Python 3.11 (numpy 1.26) and 3.13 (numpy 2.5), then the same installed-zip
# Blender tests on every Blender of the matrix. All venvs are made first, so a pinned bpy that
# has left the package index stops the run before any test.
# Two at a time where the jobs share nothing: the venvs (mostly waiting on downloads) and the
# two engine suites (each single-threaded; their compiled-loop caches are named per Python).
# The Blender suites run one by one: their watchdog and time-limit tests measure wall time.
# --output-sync prints each job's output whole when it ends, not interleaved (GNU make 4+;
# make 3.81, as macOS ships it, runs the pairs with their output interleaved).
PAIR := --no-print-directory -j2 $(if $(filter 3.%,$(MAKE_VERSION)),,--output-sync=target)
test:
	$(MAKE) $(PAIR) venvs
	$(MAKE) --no-print-directory lint test-engine build test-matrix $(if $(filter 0,$(shell id -u)),test-gui,no-gui)

test-engine:
	$(MAKE) $(PAIR) test-engine-311 test-engine-313

test-engine-311: venv
	$(PY) $(ENGINE_PYTEST)

test-engine-313: .venv-bpy53/$(STAMP)
	$(PY313) $(ENGINE_PYTEST)

# Blender tests on Blender 5.0 only (the quick loop); test-matrix runs all five.
test-blender: test-blender-50

test-matrix: $(addprefix test-blender-,42 45 50 52 53)

test-lts: $(addprefix test-blender-,42 45 52)

# Without root there is no chroot: say so loudly (CI runs as root and always runs test-gui).
no-gui:
	@echo "make test: NOT running the real-window tests (tests/gui): they need root (make test-gui as root)" >&2

# A real Blender 4.3 window (Debian 13's package in a chroot under Xvfb, real input by xdotool).
# Needs root (debootstrap, mounts); the chroot is made once (~3 min) and reused, see tools/window.
test-gui: venv build
	tools/window/make_chroot.sh
	$(PY) $(GUI_PYTEST)

# $(1) Blender (42 = 4.2), $(2) its venv
define blender_rule
test-blender-$(1): $(2)/$(STAMP) build
	$(2)/bin/python $$(BLENDER_PYTEST)
endef
$(eval $(call blender_rule,42,.venv-bpy42))
$(eval $(call blender_rule,45,.venv-bpy45))
$(eval $(call blender_rule,50,.venv))
$(eval $(call blender_rule,52,.venv-bpy52))
$(eval $(call blender_rule,53,.venv-bpy53))

lint: venv             ## ruff (configured in ruff.toml); the first step of `make test`
	$(PY) -m ruff --version >/dev/null 2>&1 || $(PY) -m pip install --disable-pip-version-check -q -r requirements-lint.txt
	$(PY) -m ruff check .

demo: venv build       ## out/demo.blend, demo.png, demo_refit.png; the rendered out/squash_strip.png
	$(PY) tools/demo.py
	$(PY) tools/demo_strip.py

bench: venv
	@for f in bench/*.py; do [ -e "$$f" ] || continue; echo "== $$f"; $(PY) "$$f" || exit 1; done

clean:
	rm -rf build dist out .pytest_cache
