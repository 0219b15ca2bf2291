# One entry point: `make test` (setup + pytest), `make demo` (small benchmark sweep + plots + report).
PY        ?= python3
VENV      ?= .venv
VPY       := $(VENV)/bin/python
STAMP     := $(VENV)/.installed
TORCH_SPEC ?= torch==2.13.0
APT_PKGS  := gfortran g++ libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: setup sysdeps test demo bench clean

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
	rm -rf $(VENV) .pytest_cache
