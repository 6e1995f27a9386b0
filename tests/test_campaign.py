"""Issue 9: campaigns. A small campaign end to end through the CLI, the cache and resume, the same
records from every executor (serial, process pool, a Dask cluster on 127.0.0.1), bad input."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from host_tools.campaign.definitions import CAMPAIGNS, pct, required_adev
from host_tools.campaign.engine import CampaignError, Chunk, run_chunks

ROOT = Path(__file__).resolve().parents[1]
SMALL_T3 = ["--set", "satellites=2", "--set", "days=1", "--set", "lats=30", "--set", "chunk_satellites=1"]


def campaign_cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "host_tools.campaign.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def small_chunks(name="table3", **opts):
    c = CAMPAIGNS[name]
    o = {k: v for k, (v, _h) in c.options.items()}
    o.update(seed=1, **opts)
    return c.chunks(o)


@pytest.fixture(scope="module")
def small_table3(tmp_path_factory):
    out = tmp_path_factory.mktemp("t3")
    p = campaign_cli("table3", *SMALL_T3, "--out", out, "--workers", "2")
    assert p.returncode == 0, p.stderr
    return out, p


def test_small_table3_end_to_end(small_table3):
    out, p = small_table3
    for name in ("records.csv", "summary.json", "table.md", "run.json", "figure1_cdf.png"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(out / "records.csv")))
    assert rows and {r["n_passes"] for r in rows} == {"1", "2", "3"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lat30-3pass"]["paper_h68_m"] == 4.2 and summary["lat30-1pass"]["solves"] > 0
    md = (out / "table.md").read_text()
    assert "Table 3" in md and "Error budget" in md and "Regenerate: `ssp-campaign table3" in md
    # the formal sigma (tracking-noise CRB) is below the error: the budget's systematic part is real
    assert summary["lat30-1pass"]["median_sigma_h_m"] < summary["lat30-1pass"]["h68_m"]
    assert "chunks" in p.stderr          # the progress line


def test_multi_pass_beats_single_pass(small_table3):
    """Figure 1's message, which must hold at any scale: more passes, smaller errors."""
    s = json.loads((small_table3[0] / "summary.json").read_text())

    def h(key, q):      # null in the summary: unbounded (a solve without an estimate)
        v = s[key][q]
        return math.inf if v is None else v

    assert h("lat30-3pass", "h68_m") < h("lat30-1pass", "h68_m")
    assert h("lat30-2pass", "h50_m") < h("lat30-1pass", "h50_m")
    assert s["lat30-1pass"]["paper_h95_m"] is None       # the paper's "> 1000", strict JSON


def test_interrupted_campaign_resumes_from_the_cache(tmp_path):
    chunks = small_chunks(satellites=2, days=0.5, lats=[0.0], chunk_satellites=1)
    first, st1 = run_chunks("t", chunks, tmp_path, "serial", progress=False)
    assert st1["computed"] == len(chunks) == 2
    # an interrupted run: one chunk's file never got written (and a torn one is ignored)
    files = sorted(tmp_path.glob("*.json"))
    files[0].unlink()
    again, st2 = run_chunks("t", chunks, tmp_path, "serial", progress=False)
    assert st2["computed"] == 1 and st2["cached"] == 1 and again == first
    files[1].write_text('{"format": 1, "records": [')          # torn by a kill
    again, st3 = run_chunks("t", chunks, tmp_path, "serial", progress=False)
    assert st3["computed"] == 1 and again == first
    # a changed setting recomputes: the cache keys on the arguments
    changed = small_chunks(satellites=2, days=0.5, lats=[0.0], chunk_satellites=1, rate=0.1)
    _, st4 = run_chunks("t", changed, tmp_path, "serial", progress=False)
    assert st4["computed"] == 2


def test_cli_resume_uses_the_cache(small_table3):
    out, _ = small_table3
    before = (out / "records.csv").read_text()
    p = campaign_cli("table3", *SMALL_T3, "--out", out, "--quiet")
    assert p.returncode == 0, p.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["computed"] == 0 and run["cached"] == run["chunks"]
    assert (out / "records.csv").read_text() == before


def test_process_pool_gives_the_serial_records():
    chunks = small_chunks(satellites=2, days=0.5, lats=[60.0], chunk_satellites=1)
    serial, _ = run_chunks("t", chunks, None, "serial", progress=False)
    pooled, st = run_chunks("t", chunks, None, "process", workers=2, progress=False)
    assert st["executor"] == "process" and pooled == serial


def test_dask_cluster_on_loopback_gives_the_serial_records():
    distributed = pytest.importorskip("distributed")
    chunks = small_chunks(satellites=2, days=0.5, lats=[0.0], chunk_satellites=1)
    serial, _ = run_chunks("t", chunks, None, "serial", progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        got, st = run_chunks("t", chunks, None, cluster.scheduler_address, progress=False)
    assert st["executor"] == "dask" and got == serial


def test_unreachable_dask_scheduler_is_a_clear_error():
    pytest.importorskip("distributed")
    with pytest.raises(CampaignError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        run_chunks("t", [Chunk("a", "host_tools.campaign.cases:seeds_chunk", {})], None, "tcp://127.0.0.1:9",
                   progress=False)


@pytest.mark.parametrize("args, msg", [
    (["nope"], "unknown campaign 'nope'"),
    (["table3", "--set", "days"], "expected KEY=VALUE"),
    (["table3", "--set", "dayz=3"], "table3 has no option 'dayz'"),
    (["table3", "--set", "days=three"], "--set days='three': not a float"),
    (["table3", "--set", "lats=a,b"], "not a list"),
    (["table3", "--set", "days=-1"], "must be at least 0"),
    (["table3", "--executor", "mpi"], "unknown executor 'mpi'"),
    (["table3", "--workers", "0"], "--workers 0: at least 1"),
    (["table4", "--set", "cases=dual,nope"], "unknown case nope; known: all or outdoor, typical-as-given"),
    (["table4", "--set", "cases=,"], "unknown case (none given)"),
])
def test_bad_input_exits_2_with_one_line(args, msg, tmp_path):
    p = campaign_cli(*args, "--out", tmp_path / "o")
    assert p.returncode == 2 and msg in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_help_and_options_teach():
    p = campaign_cli("--help")
    assert p.returncode == 0 and all(name in p.stdout for name in CAMPAIGNS) and "resumes" in p.stdout
    p = campaign_cli("oscillator", "--options")
    assert p.returncode == 0 and "every" in p.stdout and "default" in p.stdout


def test_percentiles_count_failed_solves_as_worst():
    assert pct([1.0, 2.0, math.inf], 50) == 2.0
    assert pct([1.0, 2.0, math.inf], 95) == math.inf
    assert not math.isnan(pct([1.0, math.inf], 68))


def test_required_adev_interpolates_the_sweep():
    adev = np.array([1e-12, 1e-11, 1e-10])
    h68 = np.array([1.0, 10.0, 100.0])        # h68 ~ adev: the 50 m point is at 5e-11 in log-log
    assert required_adev(adev, h68, 50.0) == pytest.approx(10 ** (-11 + math.log10(5.0)), rel=1e-9)
    assert required_adev(adev, h68, 0.5) is None
    assert required_adev(adev, h68, 1e3) == pytest.approx(1e-10)


@pytest.mark.parametrize("name", ["table4", "table5", "oscillator", "sensitivity"])
def test_every_campaign_runs_small(name, tmp_path):
    small = {"table4": ["--set", "seeds=2", "--set", "budget_seeds=1"], "table5": ["--set", "seeds=2"],
             "oscillator": ["--set", "every=86", "--set", "days=0.25", "--set", "chunk_satellites=3"],
             "sensitivity": ["--set", "seeds=1"]}[name]
    p = campaign_cli(name, *small, "--out", tmp_path, "--workers", "2", "--quiet")
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "table.md").read_text().startswith("###")
    assert list(tmp_path.glob("*.png")) or name == "table5"
    if name == "table4":
        # the integrity columns count what they say: the records' tests and bounds, per case
        summary = json.loads((tmp_path / "summary.json").read_text())
        recs = list(csv.DictReader((tmp_path / "records.csv").open()))
        case = summary["iov-outdoor-typical|cold"]
        mine = [r for r in recs if r["label"] == "iov-outdoor-typical|cold"]
        assert case["runs"] == len(mine) == 2
        assert case["chi2_failed"] == sum(r["chi2_pass"] == "False" for r in mine)
        assert case["bound_missed"] == sum(float(r["h_m"]) > float(r["bound_m"]) for r in mine)


def test_table4_runs_the_cases_asked_for(tmp_path):
    """--set cases runs those cases alone (the no-ionosphere reference among them), and
    budget_seeds=0 leaves the budgets out of the chunks and the table."""
    p = campaign_cli("table4", "--set", "seeds=1", "--set", "budget_seeds=0", "--set", "cases=no-ionosphere,dual",
                     "--out", tmp_path, "--workers", "1", "--quiet")
    assert p.returncode == 0, p.stderr
    recs = list(csv.DictReader((tmp_path / "records.csv").open()))
    assert sorted(r["label"] for r in recs) == ["iov-outdoor-dual|cold", "iov-outdoor|cold|no-ionosphere"]
    table = (tmp_path / "table.md").read_text()
    assert "no ionosphere at all (reference)" in table and "X1 + X5" in table
    assert "Error budget" not in table and "indoor" not in table


def test_exact_data_through_the_campaign_path_gives_millimetres():
    """The Table 3 chunk on exact data (no noise, constant clock, no atmosphere): every multi-pass
    solve and every single pass culminating above 1 deg lands within a millimetre of the truth from
    a cold start, so the campaign's own plumbing (truth, pass grouping, seeds) adds nothing."""
    from host_tools.campaign.cases import satellite_passes_chunk

    recs = satellite_passes_chunk(30.0, [1, 2, 101], 1.0, 1, 0.2, "ocxo", errors="none")
    assert {r["n_passes"] for r in recs} == {1, 2, 3}
    checked = [r for r in recs if r["n_passes"] > 1 or r["max_el_deg"] > 1.0]
    assert len(checked) >= len(recs) - 2
    worst = max(r["h_m"] for r in checked)
    assert worst < 1e-3, [(r["sv"], r["first_pass"], r["n_passes"], r["h_m"]) for r in checked if r["h_m"] >= 1e-3]
