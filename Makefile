# Two entry points: `make demo` (the main job on shipped defaults) and `make test`.
# Both create or refresh .venv idempotently. torch==2.13.0 is installed first: it is the
# CPU build on this machine's disk; asking pip for plain `torch` would fetch a CUDA build.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint setup bench figures weights fss tables policy seeds gauntlet clean bag-demo

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/ncl-nav dataset generate --domains office,lab --samples 240 --resolution 160x120 \
		--seed 0 --workers 2 --out runs/demo/dataset
	$(BIN)/ncl-nav dataset preview runs/demo/dataset --out runs/demo/preview.png
	@echo "preview written to runs/demo/preview.png"
	$(BIN)/ncl-nav fss eval --methods ncl,vision,panet --shots 1 --seeds 1 --out runs/demo/fss
	$(BIN)/ncl-nav demo --out runs/demo

# Lint (ruff) and the import contract (import-linter, see pyproject.toml).
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

# Lint first, then the tests: TEST_WORKERS pytest-xdist processes (CI has 2 cores), each test
# file on one worker (its module fixtures built once).
TEST_WORKERS ?= 2
test: lint
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=15

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_world.py
	$(BIN)/python benchmarks/bench_textures.py
	$(BIN)/python benchmarks/bench_fss.py
	$(BIN)/python benchmarks/bench_ppo.py

# The chair-leg gauntlet episode suite (ncl_nav/suites/gauntlet.json): 4 tiers x 17 episodes on each
# novel domain, at most 2 per building. About 10 min on 2 cores.
gauntlet: $(STAMP)
	$(BIN)/ncl-nav benchmark gauntlet --out ncl_nav/suites/gauntlet.json

# The shipped policy's recipe: DAgger warm start + PPO, oracle masks, mask shield (37 min on 2 cores
# when it was made). The shipped file was made on the ideal sensors, before the realistic preset
# became the default; this target now trains on the realistic ones (as `make seeds` does).
policy: $(STAMP)
	$(BIN)/ncl-nav train --perception oracle --shield mask --timesteps 150000 --n-envs 2 --seed 0 \
		--bc-episodes 200 --dagger-rounds 3 --dagger-episodes 80 --learning-rate 1e-4 --target-kl 0.02 \
		--eval-every 25000 --out runs/ppo/oracle-mask-dagger
	cp runs/ppo/oracle-mask-dagger/policy.safetensors ncl_nav/policies/oracle-mask.safetensors
	cp runs/ppo/oracle-mask-dagger/provenance.json ncl_nav/policies/oracle-mask.json

# Step 3's multi-seed campaign: the shipped recipe with three seeds (protocol a; on the realistic
# sensors, the default since step 2 — the shipped file was trained on the ideal ones — and on
# randomised buildings, as step 3 asks, where the shipped file saw the four base domains); then
# protocol b for ncl, vision and panet: each seed's protocol-(a) policy trained on for OWN_RECIPE's
# 50k PPO steps with the perception's own masks in the loop (no DAgger round: the pilots in
# docs/results/ppo.md found that a DAgger warm start on the own masks does harm, and training from
# scratch costs 2-3.5 h a run); then both protocols on the gauntlet. About 1.5-2 h of 2 cores per
# protocol-(a) run, 25-45 min per protocol-(b) run (23-45 measured) and 15-45 min per gauntlet
# configuration: many sessions, and a session's runs/ folder may not outlive it. So each
# finished policy is copied with its provenance into $(SEED_POLICIES)/<perception>-mask/seed<N>
# (committed: a later run skips it), and the gauntlet reports and their stores of finished
# configurations are written into docs/results/seeds-{a,b} (committed: a later run reuses them;
# seeds-b starts from seeds-a's, the protocol-(a) rows it pairs with). Within a session, PPO
# resumes from its 25k-step checkpoints and the warm start once saved. A kept policy is not
# checked against the recipe: after changing one, delete the kept files to train them anew.
RECIPE := --shield mask --domains randomized --timesteps 150000 --n-envs 2 --bc-episodes 200 --dagger-rounds 3 \
	--dagger-episodes 80 --learning-rate 1e-4 --target-kl 0.02 --eval-every 25000 --workers 1
OWN_RECIPE := --shield mask --domains randomized --timesteps 50000 --n-envs 2 --learning-rate 1e-4 --target-kl 0.02 \
	--eval-every 25000 --workers 1
SEED_POLICIES := benchmarks/policies
OWN := ncl vision panet
seeds: $(STAMP)
	for s in 0 1 2; do f=$(SEED_POLICIES)/oracle-mask/seed$$s; test -f $$f.safetensors && continue; \
		$(BIN)/ncl-nav train --perception oracle $(RECIPE) --seeds $$s --out runs/ppo/oracle-mask-seeds || exit 1; \
		mkdir -p $(SEED_POLICIES)/oracle-mask && cp runs/ppo/oracle-mask-seeds/seed$$s/provenance.json $$f.json && \
		cp runs/ppo/oracle-mask-seeds/seed$$s/policy.safetensors $$f.tmp && mv $$f.tmp $$f.safetensors || exit 1; \
		done
	for s in 0 1 2; do for p in $(OWN); do f=$(SEED_POLICIES)/$$p-mask/seed$$s; test -f $$f.safetensors && continue; \
		$(BIN)/ncl-nav train --perception $$p --init-policy $(SEED_POLICIES)/oracle-mask/seed$$s.safetensors \
			$(OWN_RECIPE) --seeds $$s --out runs/ppo/$$p-mask-own || exit 1; \
		mkdir -p $(SEED_POLICIES)/$$p-mask && cp runs/ppo/$$p-mask-own/seed$$s/provenance.json $$f.json && \
		cp runs/ppo/$$p-mask-own/seed$$s/policy.safetensors $$f.tmp && mv $$f.tmp $$f.safetensors || exit 1; \
		done; done
	$(BIN)/ncl-nav benchmark seeds --suite gauntlet --perceptions ncl,vision,oracle --shields mask --workers 1 \
		--policies $$(for s in 0 1 2; do printf '%s,' $(SEED_POLICIES)/oracle-mask/seed$$s.safetensors; done | sed 's/,$$//') \
		--out docs/results/seeds-a
	mkdir -p docs/results/seeds-b/configs && for c in docs/results/seeds-a/configs/*.json; do \
		test -e docs/results/seeds-b/configs/$$(basename $$c) || cp $$c docs/results/seeds-b/configs/ || exit 1; done
	$(BIN)/ncl-nav benchmark seeds --suite gauntlet --perceptions $$(echo $(OWN) | tr ' ' ,) --shields mask --workers 1 \
		--policies $$(for s in 0 1 2; do printf '%s,' $(SEED_POLICIES)/oracle-mask/seed$$s.safetensors; done | sed 's/,$$//') \
		--out docs/results/seeds-b --own-policies \
		$$(for p in $(OWN); do for s in 0 1 2; do printf '%s=$(SEED_POLICIES)/%s-mask/seed%s.safetensors,' $$p $$p $$s; done; done | sed 's/,$$//')

# The shipped few-shot weights (ncl/weights/), each with its provenance JSON, pretrained on the
# standard base set on the default (realistic) sensors, one torch thread each (so two can run side
# by side with the same result). About 30-40 min per RGB-D method on 2 cores, 10 min for vision.
# Interrupted runs resume from their checkpoints.
weights: $(STAMP)
	for m in ncl panet vision cwt bam; do $(BIN)/ncl-nav fss pretrain --method $$m --steps 4000 --batch 8 --seed 0 --threads 1 --out ncl/weights || exit 1; done

# The few-shot evaluation (novel buildings, 1/5-shot, 5 seeds) into runs/fss, and the qualitative figure.
fss: $(STAMP)
	$(BIN)/ncl-nav fss eval --methods ncl,vision,panet --shots 1,5 --seeds 5 --domains novel --out runs/fss
	$(BIN)/ncl-nav fss figure --methods vision,ncl --out docs/results/fss_qualitative.png

# The paper tables (docs/results/): Table II's CMX rows on the shipped 4000-step weights,
# then every table on DFormer with all its methods pretrained for 1500 steps (the 2-core budget of
# one session; pretrained on demand into runs/fss/w1500, about 8 min each). About 2.5 h in all.
tables: $(STAMP)
	$(BIN)/ncl-nav fss tables --table main --fusion cmx --threads 1 --out docs/results/cmx
	$(BIN)/ncl-nav fss tables --table all --fusion dformer --steps 1500 --weights-dir runs/fss/w1500 \
		--threads 1 --figure docs/results/fss_fig5.png --out docs/results/dformer

# The README's figures: one drive per domain (one frame each), and one env composite frame.
figures: $(STAMP)
	$(BIN)/ncl-nav dataset generate --domains all --samples 1400 --samples-per-shard 200 --seed 1 \
		--workers 2 --out runs/figures/dataset
	$(BIN)/ncl-nav dataset preview runs/figures/dataset --rows 7 --out docs/preview.png
	$(BIN)/ncl-nav env render --domains cafeteria --seed 3 --steps 40 --out docs/render.png

clean:
	rm -rf runs .pytest_cache

# Real-data walkthrough (docs/real-data.md) on a simulated bag: drive -> ROS 1 bag (JPEG images,
# jittered scans with decoys at 15 Hz) -> bag import -> a polygon annotator's label of frame 0 ->
# NCL adapted to it -> masks, overlay video and shield replay for the whole drive. Under 3 minutes.
BAG_DEMO := runs/bag-demo
bag-demo: $(STAMP)
	$(BIN)/ncl-nav dataset generate --domains office --samples 150 --samples-per-shard 150 \
		--resolution 160x120 --seed 3 --workers 1 --out $(BAG_DEMO)/sim
	$(BIN)/ncl-nav dataset export-bag $(BAG_DEMO)/sim --out $(BAG_DEMO)/drive.bag --image-encoding jpeg \
		--scan-jitter 0.005 --scan-rate 15
	$(BIN)/ncl-nav bag import $(BAG_DEMO)/drive.bag --image-topic /camera/image_raw/compressed --scan-topic /scan \
		--camera-info-topic /camera/camera_info --odom-topic /odom --slop 0.2 --out $(BAG_DEMO)/drive
	$(BIN)/ncl-nav labels simulate $(BAG_DEMO)/sim --frames 0 --name stamp --out $(BAG_DEMO)/labels
	$(BIN)/ncl-nav labels import $(BAG_DEMO)/labels --data $(BAG_DEMO)/drive
	$(BIN)/ncl-nav fss adapt --data $(BAG_DEMO)/drive --support 0 --method ncl --out $(BAG_DEMO)/adapted.safetensors
	$(BIN)/ncl-nav segment --data $(BAG_DEMO)/drive --adapted $(BAG_DEMO)/adapted.safetensors \
		--truth $(BAG_DEMO)/sim --out $(BAG_DEMO)/segment
	@echo "overlay video: $(BAG_DEMO)/segment/overlay.mp4"
