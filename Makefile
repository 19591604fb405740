# vmavc: every target runs the project's own virtual environment, .venv/bin/python.
PY      := .venv/bin/python
ENV     ?= cartpole
ROOT    ?= .
SEED    ?= 0
WORKERS ?= 2
# PyTorch pinned to the builds this project is measured with (CPU here, CUDA where present).
TORCH   ?= torch==2.14.1 torchvision==0.29.1
STAGE    = --env $(ENV) --root $(ROOT) --seed $(SEED)

.PHONY: venv test pipeline collect bench bench-collect smoke clean-venv

venv: .venv/.installed

.venv/.installed: pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip 2>&1 | grep -v "is ignored" || true
	$(PY) -c "import torch, torchvision" 2>/dev/null || $(PY) -m pip install -q $(TORCH) 2>&1 | grep -v "is ignored" || true
	$(PY) -m pip install -q -e ".[dev]" 2>&1 | grep -v "is ignored" || true
	$(PY) -c "import vmavc, torch, gymnasium, h5py, pygame, tyro"
	touch $@

test: venv
	$(PY) -m pytest -q

collect: venv
	$(PY) stages/01_collect.py $(STAGE) --workers $(WORKERS)

# The whole pipeline for ENV, stage by stage; each stage resumes or skips finished work.
pipeline: venv collect

bench-collect: venv
	$(PY) stages/bench_collect.py --env $(ENV)

bench: bench-collect

clean-venv:
	rm -rf .venv
