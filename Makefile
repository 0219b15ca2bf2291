# One entry point: `make test` (setup + pytest; `make test-fast` leaves out the slow tests), `make demo`
# (small benchmark sweep + plots + report).
PY        ?= python3
VENV      ?= .venv
VPY       := $(VENV)/bin/python
STAMP     := $(VENV)/.installed
TORCH_SPEC ?= torch==2.13.0
APT_PKGS  := gfortran g++ libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6

.PHONY: setup sysdeps test test-fast test-numpy2 demo clean

setup: $(STAMP)

# escnn's py3nj needs a Fortran compiler; compile=True (torch.compile on CPU) a C++ compiler; headless
# rendering needs EGL (Mesa).
sysdeps:
	@missing=$$(for p in $(APT_PKGS); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing system packages: $$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else echo "error: missing system packages: $$missing (install them with apt-get as root)" >&2; exit 1; fi; \
	fi

# TORCH_INDEX_URL: where torch comes from, e.g. https://download.pytorch.org/whl/cpu for the CPU-only build
# (the default index serves the large CUDA build on Linux).
TORCH_INDEX_URL ?=

# CONSTRAINTS: the versions the committed reference results ran with (empty: the newest that pyproject allows).
CONSTRAINTS ?= constraints.txt

$(STAMP): pyproject.toml $(CONSTRAINTS) | sysdeps
	@test -x $(VPY) || { echo "==> creating $(VENV) with $(PY)"; $(PY) -m venv $(VENV); }
	@echo "==> updating pip"
	$(VPY) -m pip install -q -U pip
	@# pinned first: on our machines this is the local CPU build (an open `torch` range could pull a CUDA build)
	@echo "==> installing $(TORCH_SPEC)$(if $(TORCH_INDEX_URL), from $(TORCH_INDEX_URL)) (the largest download)"
	$(VPY) -m pip install $(if $(TORCH_INDEX_URL),--index-url $(TORCH_INDEX_URL)) "$(TORCH_SPEC)"
	@echo "==> installing gmdp and its extras .[all] (editable)"
	$(VPY) -m pip install $(if $(CONSTRAINTS),-c $(CONSTRAINTS)) -e ".[all]"
	@touch $(STAMP)
	@echo "==> installed: run $(VENV)/bin/gmdp-bench, or 'source $(VENV)/bin/activate' first"

test: setup
	$(VPY) -m pytest -q

# The suite without the tests marked slow (pyproject's `slow` marker): for the edit-test loop. CI runs `make test`.
test-fast: setup
	$(VPY) -m pytest -q -m "not slow"

# The agents as `pip install ".[agents,bench]"` gives them, without escnn: a second venv with numpy >= 2
# (nothing to compile) runs the equivariant agents' tests (those needing escnn skip), SAC's (SB3) and an
# eq-tdmpc sweep with the fourier backend. CI runs it after `make test`.
NP2_VENV  ?= .venv-numpy2
NP2_PY    := $(NP2_VENV)/bin/python
NP2_TESTS := $(addprefix tests/agents/,test_irreps.py test_fourier.py test_eq_networks.py test_eq_agent.py test_eq_continuous.py \
	test_interface.py test_sac.py) tests/benchmarks/test_bench_sweep.py::test_eq_tdmpc_default_backend_needs_no_escnn

$(NP2_VENV)/.installed: pyproject.toml
	@test -x $(NP2_PY) || $(PY) -m venv $(NP2_VENV)
	$(NP2_PY) -m pip install -q -U pip
	$(NP2_PY) -m pip install -q "$(TORCH_SPEC)"
	$(NP2_PY) -m pip install -q ".[agents,bench,dev]"
	@touch $@

test-numpy2: $(NP2_VENV)/.installed
	$(NP2_PY) -c "import importlib.util as u, numpy as np; assert np.lib.NumpyVersion(np.__version__) >= '2.0.0', \
	  np.__version__; assert u.find_spec('escnn') is None, 'escnn is installed in $(NP2_VENV)'"
	$(NP2_PY) -m pytest -q $(NP2_TESTS)

# Trains from scratch every time (its runs, figures and report in DEMO_OUT are replaced; DEMO_OUT is
# git-ignored): tdmpc and eq-tdmpc (dihedral group D4, fourier backend) on GMDP/Reacher-easy-v0 at preset
# `demo`, 2 seeds, one run per core. Its length, evaluation cadence and episodes are the preset's
# (agents/presets.py). See the README's "make demo" section for what to expect.
DEMO_OUT ?= demo-out
DEMO_RUN := --envs GMDP/Reacher-easy-v0 --seeds 2 --preset demo --set backend=fourier --workers 2 --threads 1 \
	--out $(DEMO_OUT)/runs
demo: setup
	@test -n "$(strip $(DEMO_OUT))" || { echo "error: DEMO_OUT is empty" >&2; exit 2; }
	rm -rf $(DEMO_OUT)/runs $(DEMO_OUT)/plots $(DEMO_OUT)/report.md
	$(VENV)/bin/gmdp-bench run --algos eq-tdmpc:D4,tdmpc $(DEMO_RUN)
	$(VENV)/bin/gmdp-bench plot $(DEMO_OUT)/runs --out $(DEMO_OUT)/plots
	$(VENV)/bin/gmdp-bench report $(DEMO_OUT)/runs --out $(DEMO_OUT)/report.md
	@echo "==> demo done: report $(DEMO_OUT)/report.md, figures $(DEMO_OUT)/plots/"

clean:
	rm -rf $(VENV) $(NP2_VENV) .pytest_cache
