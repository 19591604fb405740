# vmavc: every target runs the project's own virtual environment, .venv/bin/python.
PY      := .venv/bin/python
ENV     ?= cartpole
ROOT    ?= .
SEED    ?= 0
WORKERS ?= 2
# `make test`'s pytest-xdist processes, each running one test file at a time (CI's machine has 2 cores)
TEST_WORKERS ?= 2
# PyTorch pinned to the builds this project is measured with (CPU here, CUDA where present).
TORCH   ?= torch==2.14.1 torchvision==0.29.1
STAGE    = --env $(ENV) --root $(ROOT) --seed $(SEED)

.PHONY: lint venv test pipeline collect vae encode mdnrnn avf controller evaluate dream play fidelity routes hazard probe smoke bench bench-collect bench-dream experiment compare curve temperature report viewer clean-venv venv-dreamer

venv: .venv/.installed

.venv/.installed: pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PY) -c "import torch, torchvision" 2>/dev/null || $(PY) -m pip install -q $(TORCH) 2>&1 | grep -v "is ignored" || true
	$(PY) -m pip install -q -e ".[dev]" 2>&1 | grep -v "is ignored" || true
	$(PY) -c "import vmavc, torch, gymnasium, h5py, pygame, tyro"
	touch $@

test: venv
	@command -v chromium >/dev/null || echo "note: the browser test of the viewer is skipped: install Chromium (apt-get install chromium)"
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

collect: venv
	$(PY) stages/01_collect.py $(STAGE) --data.workers $(WORKERS) $(ARGS)
vae: venv
	$(PY) stages/02_train_vae.py $(STAGE) $(ARGS)
encode: venv
	$(PY) stages/03_encode.py $(STAGE) $(ARGS)
mdnrnn: venv
	$(PY) stages/04_train_mdnrnn.py $(STAGE) $(ARGS)
avf: venv
	$(PY) stages/05_train_avf.py $(STAGE) $(ARGS)
controller: venv
	$(PY) stages/06_train_controller.py $(STAGE) $(ARGS)
evaluate: venv
	$(PY) stages/07_evaluate.py $(STAGE) $(ARGS)
dream: venv
	$(PY) stages/visualize_dream.py $(STAGE) $(ARGS)
# A person inside the dream (a pygame window; keys in vmavc/views/play.py; ARGS="--record play.gif")
play: venv
	$(PY) stages/play.py $(STAGE) $(ARGS)

# Diagnostics (tools/): the dream's return on held-out real action sequences; the env's figure of
# the agent's real episodes (penetration: routes.png); the dream's failure hazard against the true one.
fidelity: venv
	$(PY) tools/dream_fidelity.py $(STAGE) $(ARGS)

routes: venv
	$(PY) tools/episode_figure.py $(STAGE) $(ARGS)

# Does V see the state? A linear probe z -> true state on held-out frames: checkpoints/ENV/probe.json
probe: venv
	$(PY) tools/probe.py $(STAGE) $(ARGS)

hazard: venv
	$(PY) tools/hazard.py $(STAGE) $(ARGS)

# The whole pipeline for ENV, stage by stage; each stage resumes or skips finished work.
pipeline: venv
	$(PY) stages/run_pipeline.py $(STAGE) --data.workers $(WORKERS) $(ARGS)

# The whole pipeline on tiny settings (--preset smoke) under ROOT (a temporary folder by default).
smoke: venv
	@root=$(if $(filter command line environment,$(origin ROOT)),$(ROOT),$$(mktemp -d)); \
	$(PY) stages/run_pipeline.py --env $(ENV) --root $$root --preset smoke --data.workers 1 $(ARGS) && \
	echo "smoke: $$root/checkpoints/$(ENV)/eval.json"

bench-collect: venv
	$(PY) tools/bench_collect.py --env $(ENV) $(ARGS)

bench-dream: venv
	$(PY) tools/bench_dream.py --env $(ENV) $(ARGS)

bench: bench-collect bench-dream

lint: venv
	$(PY) -m ruff check vmavc stages tools tests

# Every seed of the whole pipeline, each under runs/ENV/seedK -> runs/ENV/experiment.json.
experiment: venv
	$(PY) tools/experiment.py --env $(ENV) --data.workers $(WORKERS) $(ARGS)

clean-venv:
	rm -rf .venv

# The comparison's dreamerv3 row: sheeprl 0.8.4 (DreamerV3) in a venv of its own, .venv-dreamer (its pins,
# lightning, hydra and moviepy's pillow<12, stay out of .venv), with the same torch and this package (-e).
DREAMER_PY := .venv-dreamer/bin/python
venv-dreamer: .venv-dreamer/.installed

.venv-dreamer/.installed: pyproject.toml
	test -x $(DREAMER_PY) || python3 -m venv .venv-dreamer
	echo '*' > .venv-dreamer/.gitignore
	$(DREAMER_PY) -c "import torch, torchvision" 2>/dev/null || $(DREAMER_PY) -m pip install -q $(TORCH) 2>&1 | grep -v "is ignored" || true
	$(DREAMER_PY) -m pip install -q -e ".[dreamer]" 2>&1 | grep -v "is ignored" || true
	$(DREAMER_PY) -c "import vmavc, sheeprl, lightning, hydra; from sheeprl.algos.dreamer_v3 import dreamer_v3"
	touch $@

# The comparison table (Tables 1-2, Fig. 7): per seed under runs/ENV/seedK (the pipeline first where
# a seed has none), VMAV-C against an MLP critic, CMA-ES (VM-C), PGPE and random, on held-out episodes.
compare: venv
	$(PY) tools/compare.py --env $(ENV) --data.workers $(WORKERS) $(ARGS)

# Real return against real env steps: the comparison's rows at each of --budgets (ARGS="--budgets 5000 10000")
curve: venv
	$(PY) tools/curve.py --env $(ENV) --data.workers $(WORKERS) $(ARGS)

# Tables 1-2 (again by seed at the end), the costs and Fig. 7 from every env's comparison under RUNS
# -> REPORT (its figures in img/ beside it), and the page RUNS/report.html; trains nothing and writes
# no other document. The default rebuilds the committed docs/report.md from docs/results/.
RUNS    ?= docs/results
REPORT  ?= docs/report.md
# World Models' temperature table: one controller per dream tau, dream against real return
temperature: venv
	$(PY) tools/temperature.py --env $(ENV) $(ARGS)

report: venv
	$(PY) tools/report.py --runs $(RUNS) --out $(REPORT) $(ARGS)

# The page (no server): every env trained under ROOT, frame by frame -> ROOT/viewer.html
viewer: venv
	$(PY) tools/viewer.py --roots $(ROOT) --out $(ROOT)/viewer.html $(ARGS)
