# One entry point: `make test` (setup + pytest), `make demo` (small benchmark sweep + plots + report).
PY        ?= python3
VENV      ?= .venv
VPY       := $(VENV)/bin/python
STAMP     := $(VENV)/.installed
TORCH_SPEC ?= torch==2.13.0
APT_PKGS  := gfortran g++ libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: setup sysdeps test test-numpy2 demo bench clean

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

$(STAMP): pyproject.toml | sysdeps
	@test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q -U pip
	# pinned first: on our machines this is the local CPU build (an open `torch` range could pull a CUDA build)
	$(VPY) -m pip install -q "$(TORCH_SPEC)"
	$(VPY) -m pip install -q -e ".[all]"
	@touch $(STAMP)

test: setup
	$(VPY) -m pytest -q

# The agents as `pip install ".[agents,bench]"` gives them, without escnn: a second venv with numpy >= 2
# (nothing to compile) runs the equivariant agents' tests (those needing escnn skip), SAC's (SB3) and an
# eq-tdmpc sweep with the fourier backend. CI runs it after `make test`.
NP2_VENV  ?= .venv-numpy2
NP2_PY    := $(NP2_VENV)/bin/python
NP2_TESTS := $(addprefix tests/agents/,test_irreps.py test_fourier.py test_eq_networks.py test_eq_agent.py \
	test_interface.py test_sac.py) tests/benchmarks/test_bench_sweep.py::test_eq_tdmpc_with_the_fourier_backend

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

# Small on purpose (<15 min on 2 cores): smoke-size networks, 6k env steps, eq-tdmpc with the octahedral
# group (the default icosahedral one costs ~2.5x more), one run per core. Finished runs in DEMO_OUT are
# skipped and partial ones resumed: `make demo DEMO_OUT=/tmp/demo` trains from scratch elsewhere.
DEMO_OUT ?= results/demo
DEMO_RUN := --envs GMDP/PointMass3D-1ball-v0 --seeds 2 --preset smoke --steps 6000 --eval-every 1500 \
	--eval-episodes 2 --workers 2 --threads 1 --out $(DEMO_OUT)/runs
demo: setup
	$(VENV)/bin/gmdp-bench run --algos eq-tdmpc:O,tdmpc $(DEMO_RUN)
	$(VENV)/bin/gmdp-bench plot $(DEMO_OUT)/runs --out $(DEMO_OUT)/plots
	$(VENV)/bin/gmdp-bench report $(DEMO_OUT)/runs --out $(DEMO_OUT)/report.md

clean:
	rm -rf $(VENV) $(NP2_VENV) .pytest_cache
