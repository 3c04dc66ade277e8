# textile_mjx: two commands do all the setup on a fresh machine: `make train` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
EXP    ?= em_sac
export MUJOCO_GL ?= osmesa

.PHONY: setup train reproduce eval report baselines robustness cycle test test-slow lint bench peer wheels view picture clean

setup: $(STAMP)  ## create .venv with the pinned stack (quick when already done)

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "Python >= 3.11 needed, found " + sys.version.split()[0]'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $@

train: setup  ## train an experiment: make train EXP=em_sac [SEEDS=n] [STEPS=n] [DEVICES=n|all] [RESUME=1] [PROFILE=gpu|cpu|paper|none] [ARGS=...]
	$(PY) -m textile_mjx train $(EXP) $(if $(SEEDS),--seeds $(SEEDS)) $(if $(STEPS),--steps $(STEPS)) $(if $(DEVICES),--devices $(DEVICES)) $(if $(RESUME),--resume) $(if $(PROFILE),--profile $(PROFILE)) $(ARGS)

reproduce: setup  ## the whole paper, resumable -> OUT/: make reproduce [SEEDS=5] [PROFILE=gpu|cpu|paper] [OUT=reproduce] [EXPERIMENTS=a,b] [EPISODES=100] [NO_NATIVE=1] [NO_BASELINES=1] [ARGS=...]
	$(PY) -m textile_mjx reproduce --seeds $(or $(SEEDS),5) --out $(or $(OUT),reproduce) $(if $(PROFILE),--profile $(PROFILE)) $(if $(EXPERIMENTS),--experiments $(EXPERIMENTS)) $(if $(EPISODES),--episodes $(EPISODES)) $(if $(NO_NATIVE),--no-native) $(if $(NO_BASELINES),--no-baselines) $(ARGS)

eval: setup  ## evaluate a run -> RUN/eval.json: make eval RUN=runs/<exp>/<run-id> [EPISODES=100] [NO_NATIVE=1] [EXPORT=dir]
	@test -n "$(RUN)" || { echo "usage: make eval RUN=runs/<exp>/<run-id> [EPISODES=n] [NO_NATIVE=1] [EXPORT=dir]" >&2; exit 1; }
	$(PY) -m textile_mjx eval $(RUN) $(if $(EPISODES),--episodes $(EPISODES)) $(if $(NO_NATIVE),--no-native) $(if $(EXPORT),--export $(EXPORT))

report: setup  ## report/ from runs/: make report [RUNS=runs] [OUT=report] [EPISODES=100] [NO_EVAL=1] [PROTOCOL=paper|ours] [BESIDE=ours=DIR]
	$(PY) -m textile_mjx report --runs-dir $(or $(RUNS),runs) --out $(or $(OUT),report) $(if $(EPISODES),--episodes $(EPISODES)) $(if $(NO_EVAL),--no-eval) $(if $(PROTOCOL),--protocol $(PROTOCOL)) $(foreach b,$(BESIDE),--beside $(b))

baselines: setup  ## straight-line IK, trajectory optimisation, RRT-Connect on the held-out spools -> runs/baselines.json: make baselines [EPISODES=100] [RUNS=runs] [POLICIES="runs/em_sac/<id> ..."] [ARGS=...]
	$(PY) -m textile_mjx baselines --out $(or $(RUNS),runs)/baselines.json $(if $(EPISODES),--episodes $(EPISODES)) $(if $(POLICIES),--policies $(POLICIES)) $(ARGS)

robustness: setup  ## trained policies under noise, moved obstacles, new spools -> runs/robustness.json: make robustness POLICIES="runs/sac/<id> ..." [RUNS=runs] [EPISODES=50] [ARGS=...]
	@test -n "$(POLICIES)" || { echo 'usage: make robustness POLICIES="runs/<exp>/<run-id> ..." [EPISODES=n] [RUNS=runs] [ARGS=...]' >&2; exit 1; }
	$(PY) -m textile_mjx robustness $(POLICIES) --out $(or $(RUNS),runs)/robustness.json $(if $(EPISODES),--episodes $(EPISODES)) $(ARGS)

cycle: setup  ## the whole yarn cycle, policies of segments 1-3 chained -> runs/cycle.json: make cycle POLICIES="runs/em_sac/<id> runs/seg2_em_sac/<id> runs/seg3_em_sac/<id>" [RUNS=runs] [EPISODES=50]
	@test -n "$(POLICIES)" || { echo 'usage: make cycle POLICIES="<segment-1 run> <segment-2 run> <segment-3 run>" [EPISODES=n] [RUNS=runs]' >&2; exit 1; }
	$(PY) -m textile_mjx cycle $(POLICIES) --out $(or $(RUNS),runs)/cycle.json $(if $(EPISODES),--episodes $(EPISODES)) $(ARGS)

.PHONY: render
render: setup  ## MP4 + PNG filmstrip of a trained policy's path -> renders/<exp>/: make render EXP=em_sac [RUN=runs/<exp>/<run-id>] [EPISODE=i] [SEED=j] [FPS=30] [ARGS=...]
	$(PY) -m textile_mjx render $(EXP) $(if $(RUN),--run $(RUN)) $(if $(EPISODE),--episode $(EPISODE)) $(if $(SEED),--seed $(SEED)) $(if $(EPISODES),--episodes $(EPISODES)) $(if $(FPS),--fps $(FPS)) $(ARGS)

# test files run in JOBS worker processes (pytest-xdist), each file whole in one worker so that
# its module-scoped compiled fixtures are built once
JOBS ?= 2

test: setup  ## the default (fast) test suite: make test [JOBS=2]
	$(PY) -m pytest -n $(JOBS) --dist loadfile --durations=15

test-slow: setup  ## every test, the slow ones included
	$(PY) -m pytest -m '' -n $(JOBS) --dist loadfile --durations=15

lint: setup
	$(VENV)/bin/ruff check .

bench: setup  ## benchmarks -> BENCHMARKS.md
	$(PY) -m textile_mjx.bench

# torch's CPU build: PEER_TORCH='torch==2.13.0+cpu' with PyTorch's CPU index in pip's config
PEER_TORCH ?= torch>=2.3
peer: setup  ## stable-baselines3 SAC on the native (mink + MuJoCo) env to 90% held-out success -> BENCHMARKS.md: make peer [ARGS="--exp sac --profile paper --backend native ..."]
	@$(PY) -c 'import torch, stable_baselines3' 2>/dev/null || $(PY) -m pip install -q '$(PEER_TORCH)' stable-baselines3==2.9.2
	$(PY) -m textile_mjx.bench.peer $(ARGS)

# an offline GPU machine that has jax with CUDA but no package index: our other dependencies as
# wheels for its Python (see BENCHMARKS.md, "On the GPU machine", for the commands run there)
WHEEL_PY ?= 3.12
WHEEL_DIR ?= .whl
OFFLINE_WHEELS := mujoco==3.17.0 mujoco-mjx==3.17.0 brax==0.14.2 flax==0.12.8 optax==0.2.9 \
	orbax-checkpoint==0.12.13 mink==1.3.0 qpsolvers daqp gymnasium trimesh glfw pyopengl jaxopt \
	ml_collections tensorboardX flask flask_cors filelock flatbuffers ompl==2.0.1 'arch<8'

wheels:  ## wheels for an offline machine with jax preinstalled -> .whl/: make wheels [WHEEL_PY=3.12]
	$(PYTHON) -m pip download -q --no-deps --only-binary=:all: --python-version $(WHEEL_PY) \
	  --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
	  --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 --platform manylinux1_x86_64 \
	  -d $(WHEEL_DIR) $(OFFLINE_WHEELS)
	$(PYTHON) -m pip wheel -q --no-deps -w $(WHEEL_DIR) rliable==1.2.0  # an sdist on the index

view: setup  ## MuJoCo viewer on the cell (needs a display)
	$(PY) -m textile_mjx view

picture: setup  ## offscreen render of the cell -> docs/cell.png
	$(PY) -m textile_mjx picture --out docs/cell.png

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
