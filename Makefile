# make run   - install and run the main job
# make test  - install and run every test
.PHONY: install run test bench

install:
	@scripts/install.sh

run: install
	.venv/bin/betweener edit

test:
	@scripts/install.sh --browser
	.venv/bin/python -m pytest -n 2

bench: install
	.venv/bin/python benchmarks/sampler.py --cache data/bn2
