# LunarNav: every target creates the virtual environment on first use.
PYTHON  ?= python3
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
SITE    ?= demo
# torch threads of `make train` (2, as the committed CNN weights were trained; another count changes the weights slightly)
TRAIN_THREADS ?= 2
export PYTHONHASHSEED := 0

.PHONY: demo test test-all train train-lola eval-detect map qa traverse datasets \
        bench-loc bench-sim bench-ortho bench-map bench-onboard bench-traverses bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[ground,dev]"
	touch $(STAMP)

## The two commands for a newcomer.
demo: $(STAMP)          ## end-to-end run on the embedded default site, prints what it achieved
	$(PY) -m pipelines.demo

test: $(STAMP)          ## fast test suite (what CI runs)
	$(PY) -m pytest -m "not slow" -q -n 2 --dist loadfile

test-all: $(STAMP)      ## every test, slow ones included
	$(PY) -m pytest -q -n 2 --dist loadfile

## Ground side.
train: $(STAMP)         ## retrain the crater CNN into models/ (2-core CPU: ~32 min with native bfloat16, 40-44 min in float32 on a Zen 3)
	$(PY) -m catalog.detect.train --out models/crater_cnn --threads $(TRAIN_THREADS)

train-lola: $(STAMP)    ## retrain the LOLA global-DEM rim scorer on 0-90 E vs Head 2010 (CPU, ~10 min)
	$(PY) -m catalog.detect.global_dem_train --lola ../shared/data/lola --out models/lola_rim_scorer

eval-detect: $(STAMP)   ## detector precision/recall on held-out sim sites, NAC validation tiles and LOLA
	$(PY) -m catalog.detect.evaluate --out build/bench/detect.json --nac-overlay build/bench/nac_scores.png

map: $(STAMP)           ## build the crater catalog of SITE (default: demo) into build/SITE/catalog
	$(PY) -m pipelines.map --site $(SITE)

qa: $(STAMP)            ## QA report of SITE into build/SITE/qa/index.html
	$(PY) -m pipelines.qa --site $(SITE)

traverse: $(STAMP)      ## closed-loop rover traverse against the catalog of SITE
	$(PY) -m pipelines.traverse --site $(SITE)

datasets: $(STAMP)      ## the seed paper's datasets (stereo craters, RSIM-like, Rumker-like, Apollo-like)
	$(PY) -m sim datasets --out build/datasets

## Benchmarks: print a table, write JSON under build/bench/.
bench-loc: $(STAMP)
	$(PY) -m pipelines.bench.loc --jobs 2
bench-sim: $(STAMP)
	$(PY) -m pipelines.bench.sim
bench-ortho: $(STAMP)
	$(PY) -m pipelines.bench.ortho
bench-map: $(STAMP)
	$(PY) -m pipelines.bench.map
bench-onboard: $(STAMP)
	$(PY) -m pipelines.bench.onboard
bench-traverses: $(STAMP)  ## the paper's Rumker/Apollo/RSIM-like drives and a multi-tile drive (needs make map)
	$(PY) -m pipelines.bench.onboard_traverses
bench: bench-loc bench-sim bench-ortho bench-map bench-onboard bench-traverses eval-detect

clean:
	rm -rf build
