"""One quick ``granviz bench --out DIR`` run, shared by the tests of this package.

``run_charts(quick=True)`` takes about a minute on 2 cores; the chart tests
read its JSON files. No timing is asserted anywhere (speed is what the
bench prints, not what the tests check).
"""

import json

import pytest

from granviz.bench.charts import run_charts

CHARTS = ("accuracy_cost", "time_step", "scaling", "peers")


@pytest.fixture(scope="session")
def bench_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    assert run_charts(str(out), quick=True, repeats=2, log=lambda m: None) == 0
    return out


@pytest.fixture(scope="session")
def load(bench_dir):
    def _load(name):
        with open(bench_dir / f"{name}.json", encoding="utf-8") as fh:
            return json.load(fh)
    return _load
