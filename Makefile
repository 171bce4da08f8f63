# make run   - install and run the main job
# make test  - install and run every test
.PHONY: install run test bench results

install:
	@scripts/install.sh

run: install
	.venv/bin/betweener edit

test:
	@scripts/install.sh --browser
	.venv/bin/python -m pytest -n 2

bench: install
	.venv/bin/python benchmarks/sampler.py --cache data/bn2

# docs/results.md's tables, reports/eval-test.json and docs/figures/: every method on the same 1000 test windows
# (and LONG_WINDOWS more in each long-window bucket: at 1000 they take about 3 h on two cores)
LONG_WINDOWS ?= 1000
results: install
	.venv/bin/betweener eval --data data/bn2 --split test --windows 1000 --long-windows $(LONG_WINDOWS) --seed 0 --exact \
	  --checkpoint models/skel-betweener-bn2.pt \
	  $$([ -f models/skel-betweener-paper-bn2.pt ] && echo --checkpoint models/skel-betweener-paper-bn2.pt) \
	  $$([ -f models/skel-betweener-v2-bn2.pt ] && echo --checkpoint models/skel-betweener-v2-bn2.pt) \
	  $$([ -f models/twostage-bn2.pt ] && echo --checkpoint models/twostage-bn2.pt) \
	  $$([ -f models/skel-betweener-star-bn2.pt ] && echo --checkpoint models/skel-betweener-star-bn2.pt) \
	  $$([ -f models/skel-betweener-star-random-bn2.pt ] && echo --checkpoint models/skel-betweener-star-random-bn2.pt) \
	  --out reports/eval-test.json --figures docs/figures --results docs/results.md
