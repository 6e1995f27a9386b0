"""Issue 2, tests 3 and 4: zero NRT allocations per solve; the same result without the JIT."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent


def run_probe(name, **env):
    e = dict(os.environ, **env)
    proc = subprocess.run([sys.executable, str(HERE / name)], capture_output=True, text=True, env=e,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_zero_nrt_allocations_per_solve():
    res = run_probe("_nrt_probe.py", NUMBA_NRT_STATS="1")
    assert res.pop("control_ten") == [10, 10]   # an allocating kernel is seen by the counters
    for solver, r in res.items():
        assert r["status"] == 0, (solver, r)
        # the count for 20 cold solves (each ~8 candidates + a final solve) must equal that of 1:
        # nothing inside a solve allocates, only the driver's call boundary could.
        assert r["twenty"] == r["one"], (solver, r)
        assert r["warm_twenty"] == r["one"], (solver, r)
        assert r["one"] == [0, 0], (solver, r)


def test_same_result_without_jit():
    jit_all = run_probe("_nojit_probe.py")
    py_all = run_probe("_nojit_probe.py", NUMBA_DISABLE_JIT="1")
    assert set(jit_all) == set(py_all) == {"plain", "iono", "clock-process"}
    for name, jit in jit_all.items():
        py = py_all[name]
        assert jit["status"] == py["status"] == 0, name
        assert jit["iterations"] == py["iterations"], name
        np.testing.assert_allclose(py["state"], jit["state"], rtol=1e-9, atol=0.0)
        np.testing.assert_allclose(py["cov_diag"], jit["cov_diag"], rtol=1e-9)
        np.testing.assert_allclose(py["chi2_test"], jit["chi2_test"], rtol=1e-9)
