# Development tasks. `make demo` and `make test` set up .venv first (bpy, numpy, pytest, hypothesis; scipy for bench/scale.py).
PYTHON ?= python3
VENV ?= .venv
BPY_VERSION ?= 5.0.1
PY := $(VENV)/bin/python
STAMP := $(VENV)/.motion_index-$(BPY_VERSION)-2

.PHONY: venv demo test test-fast validate build bench bench-deps clean

venv: $(STAMP)

$(STAMP):
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check "bpy==$(BPY_VERSION)" numpy scipy pytest hypothesis
	@# make the repository root importable as `motion_index` (it is the extension package)
	mkdir -p $(VENV)/pkgroot
	ln -sfn "$(CURDIR)" $(VENV)/pkgroot/motion_index
	$(PY) -c "import sysconfig,pathlib; pathlib.Path(sysconfig.get_paths()['purelib'],'motion_index.pth').write_text(str(pathlib.Path('$(VENV)/pkgroot').resolve()) + '\n')"
	touch $@

demo: venv
	$(PY) -m motion_index demo --out demo.blend

# MALLOC_PERTURB_ makes glibc fill freed memory, so Python touching Blender data that was freed
# crashes every time instead of once in a while.
test: venv
	MALLOC_PERTURB_=165 $(PY) -m pytest -q

test-fast: venv
	MALLOC_PERTURB_=165 $(PY) -m pytest -q -m "not slow"

# Blender's own extension validator and builder, from the bpy wheel.
validate: venv
	$(PY) tools/extension.py validate

build: venv
	$(PY) tools/extension.py build

bench-deps: venv
	$(VENV)/bin/pip install --quiet tslearn dtaidistance "numpy<2"

# The benchmarks the docs quote; each prints its figures and ratios (docs/speed.md and
# docs/generalisation.md give the output, the timings and what was measured on which data).
DATA ?= $(or $(MOTION_INDEX_DATA),../shared/cmu)
bench: bench-deps
	$(PY) bench/parse.py
	$(PY) bench/import.py
	$(PY) bench/segmentation.py
	$(PY) bench/features_speed.py
	$(PY) bench/fusion_map.py --sweep
	$(PY) -m motion_index bench-pairs --library $(DATA)/asfamc --technique all
	$(PY) bench/library_cache.py
	$(PY) bench/library_scale.py
	$(PY) bench/scale.py
	$(PY) bench/find_similar.py --compare-kept
	$(PY) bench/generalisation.py
	$(PY) bench/match_rules.py
	$(PY) bench/fusion_tradeoff.py
	$(PY) bench/other_lab.py
	$(PY) bench/bvh_twins.py

clean:
	rm -rf $(VENV) dist wheels demo.blend
