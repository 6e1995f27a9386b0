"""Issue 5: the harness. The shipped budgets are CI's budget checks: these tests fail the build
when the reference device exceeds one."""

import copy
import json
import subprocess
import sys
import threading
from pathlib import Path
from xml.etree import ElementTree

import can
import numpy as np
import pytest
from hil_checks import ALL_FAULTS, assert_fault_accounting

from firmware_ref.can import codec
from hil.budgets import FLAGS, LIMITS, BudgetError, load_budgets
from hil.dut import ExternalDut, ProcessDut, ReferenceDut
from hil.faults import KINDS, FaultSpec, FaultSpecError
from hil.harness import evaluate, run

ROOT = Path(__file__).resolve().parents[1]
BUDGETS = ROOT / "hil" / "budgets.toml"
SHIPPED = load_budgets(BUDGETS, "iov-outdoor")


def hil_cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "hil.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def reference_report():
    return run(ReferenceDut(False), SHIPPED, scenario="iov-outdoor", seed=1)


def test_reference_device_meets_the_shipped_budgets(reference_report):
    r = reference_report
    assert r.verdict == "pass", [c.as_dict() for c in r.checks if not c.passed]
    names = {c.name for c in r.checks}
    # every budget was checked (the agreement with the reference applies to other devices)
    assert set(SHIPPED) - set(FLAGS) - {"reference_agreement_m"} <= names
    assert "integrity_chi2" in names
    assert r.stats["nrt_allocations_per_solve"] == 0.0
    for key in ("status", "iterations", "horizontal_error_m", "vertical_error_m", "sigma_h_m", "workspace_bytes",
                "nrt_allocations_per_solve", "solve_latency_ms", "frames_sent", "frames_received",
                "measurements_sent", "measurements_accepted", "measurements_rejected", "faults_injected",
                "faults_detected"):
        assert key in r.stats


def test_a_typical_day_with_its_broadcast_set_meets_its_budgets():
    """The day's truth ionosphere: the stream carries the broadcast set (CTRL_ION), the node applies
    it with its scale estimated, and the fix meets the limits of [iov-outdoor-typical], as tight as
    iov-outdoor's, the chi-square test held (it whitens the day's shape: passed in 40 of 40
    measured runs, 4 of 40 before)."""
    budgets = load_budgets(BUDGETS, "iov-outdoor-typical")
    assert budgets["horizontal_error_m"] <= SHIPPED["horizontal_error_m"] and not budgets["allow_integrity_fail"]
    dut = ReferenceDut(False)
    r = run(dut, budgets, scenario="iov-outdoor-typical", seed=1)
    assert r.verdict == "pass", [c.as_dict() for c in r.checks if not c.passed]
    assert r.stats["horizontal_error_m"] < 30.0 and r.stats["chi2_pass"] is True


def test_x1_and_x5_through_the_bus_meet_the_dual_budgets_with_the_chi_square_test_held():
    """Both signals through the bus (FD, every fault on): the node combines the pairs and leaves
    out the rows whose partner was lost, the fix meets [iov-outdoor-dual] and the chi-square test
    passes (that table does not allow it to fail)."""
    budgets = load_budgets(BUDGETS, "iov-outdoor-dual")
    assert budgets["allow_integrity_fail"] is False and budgets["horizontal_error_m"] < 50.0
    r = run(ReferenceDut(True), budgets, scenario="iov-outdoor-dual", seed=3, fd=True,
            faults=FaultSpec.parse(ALL_FAULTS))
    assert r.verdict == "pass", [c.as_dict() for c in r.checks if not c.passed]
    assert r.stats["chi2_pass"] is True and r.stats["measurements_rejected"] > 0


def test_reference_fd_with_all_faults_meets_the_budgets():
    r = run(ReferenceDut(True), SHIPPED, scenario="iov-outdoor", seed=2, fd=True, faults=FaultSpec.parse(ALL_FAULTS))
    assert r.verdict == "pass", [c.as_dict() for c in r.checks if not c.passed]
    assert sum(r.stats["faults_injected"].values()) > 20


def test_process_device_through_the_cli(tmp_path):
    """ssp-hil run --dut process: harness, python-can-remote server and ssp-node as processes."""
    rep, junit = tmp_path / "r.json", tmp_path / "r.xml"
    p = hil_cli("run", "--scenario", "iov-outdoor", "--budgets", BUDGETS, "--dut", "process", "--fd",
                "--faults", "drop=0.03,corrupt=0.03", "--report", rep, "--junit", junit)
    assert p.returncode == 0, p.stdout + p.stderr
    report = json.loads(rep.read_text())
    assert report["verdict"] == "pass" and "verdict: PASS" in p.stdout
    assert {"name", "limit", "measured", "pass"} <= set(report["checks"][0])
    assert report["stats"]["nrt_allocations_per_solve"] is None    # not measurable across processes
    assert "<testsuite" in junit.read_text() and 'failures="0"' in junit.read_text()
    suite = ElementTree.parse(junit).getroot()
    figures = {p.get("name"): p.get("value") for p in suite.find("properties")}
    assert float(figures["horizontal_error_m"]) > 0 and "solve_latency_ms" in figures and float(suite.get("time")) > 0
    case = suite.find("testcase[@name='horizontal_error_m']")
    assert case.get("classname") == "ssp-hil.iov-outdoor"
    assert {p.get("name") for p in case.find("properties")} == {"limit", "measured"}


@pytest.mark.parametrize("key", sorted(LIMITS))
def test_each_budget_kind_can_fail(reference_report, key):
    r = copy.deepcopy(reference_report)
    stat = LIMITS[key][0]
    kind = "reference"
    if key == "reference_agreement_m":   # measured for a device beside the reference, not for it
        r.stats[stat], kind = 2e-3, "command"
    measured = r.stats[stat]
    assert measured is not None
    if measured == 0:
        r.stats[stat] = 1.0   # a device that allocates: what an over-budget measurement looks like
        tight = {key: 0.0}
    else:
        tight = {key: measured * 0.5}
    evaluate(r, {**tight, "allow_integrity_fail": True}, kind, 0)
    failed = [c for c in r.checks if not c.passed]
    assert r.verdict == "fail" and [c.name for c in failed] == [key]


def test_cli_exits_1_when_a_budget_is_exceeded(tmp_path):
    b = tmp_path / "tight.toml"
    b.write_text("[iov-outdoor]\nhorizontal_error_m = 1.0\n")
    p = hil_cli("run", "--scenario", "iov-outdoor", "--budgets", b)
    assert p.returncode == 1 and "horizontal_error_m" in p.stdout and "verdict: FAIL" in p.stdout


@pytest.mark.parametrize("kind", KINDS + ("all",))
@pytest.mark.parametrize("seed", [3, 4])
def test_fault_accounting(kind, seed):
    spec = ALL_FAULTS if kind == "all" else {"drop": "drop=0.08", "dup": "dup=0.08", "reorder": "reorder=0.08",
                                              "corrupt": "corrupt=0.08", "delay": "delay=0.3",
                                              "burst": "burst=25"}[kind]
    fd = seed % 2 == 0
    r = run(ReferenceDut(fd), {"availability_s": 30, "allow_integrity_fail": True}, scenario="iov-outdoor",
            seed=seed, fd=fd,
            faults=FaultSpec.parse(spec))
    assert_fault_accounting(r.stats, kind)
    # enough good data remains for the accuracy budget
    assert r.verdict == "pass", [c.as_dict() for c in r.checks if not c.passed]


def test_a_device_that_answers_nothing_fails_with_a_reason():
    r = run(ExternalDut("virtual", "nobody-listens"), {"availability_s": 1.0}, scenario="iov-outdoor", seed=1)
    assert r.verdict == "fail"
    assert "no complete solution answering SOLVE_ID 90 within 1 s" in r.checks[-1].reason


class GarbageDevice(can.Listener):
    """Answers CTRL_SOLVE with random payloads on the solution ids (but the request's SOLVE_ID in
    SOL_Z, so the harness takes the garbage for its answer)."""

    def __init__(self, bus):
        self.bus = bus
        self.rng = np.random.default_rng(0)

    def on_message_received(self, msg):
        if msg.arbitration_id == codec.ID_CTRL_SOLVE:
            for arb in range(codec.ID_SOL_FIRST, codec.ID_SOL_LAST + 1):
                data = bytearray(self.rng.integers(0, 256, 8).tolist())
                if arb == codec.ID_SOL_Z:
                    data[5] = msg.data[0]
                self.bus.send(can.Message(arbitration_id=arb, data=bytes(data), is_extended_id=False))


def test_a_device_that_answers_garbage_fails_with_a_reason():
    bus = can.Bus(interface="virtual", channel="garbage")
    dev = GarbageDevice(bus)
    notifier = can.Notifier(bus, [dev])
    try:
        r = run(ExternalDut("virtual", "garbage"), SHIPPED, scenario="iov-outdoor", seed=1)
    finally:
        notifier.stop()
        bus.shutdown()
    assert r.verdict == "fail"
    assert any(c.reason for c in r.checks if not c.passed)


def test_a_device_that_dies_mid_run_fails_with_a_reason():
    dut = ProcessDut(fd=True)
    killed = threading.Event()

    def hook(k):
        if k == 100 and not killed.is_set():
            dut.kill_node()
            killed.set()

    r = run(dut, {"availability_s": 3.0}, scenario="iov-outdoor", seed=1, fd=True, dut_hook=hook)
    assert killed.is_set() and r.verdict == "fail"
    assert "no complete solution answering SOLVE_ID 90 within 3 s" in r.checks[-1].reason
    assert not dut.procs   # the harness ended what it started


@pytest.mark.parametrize("text, msg", [
    ("[iov-outdoor]\nhorizontal_eror_m = 3\n", "unknown budget key 'horizontal_eror_m'"),
    ("[iov-outdoor]\niterations = -1\n", "iterations = -1 is impossible"),
    ("[iov-outdoor]\nerror_3d_m = nan\n", "is not a finite number"),
    ("[iov-outdoor]\nerror_3d_m = 'ten'\n", "is not a finite number"),
    ("[iov-outdoor]\niterations = 2.5\n", "must be a whole number"),
    ("[iov-outdoor]\navailability_s = 0\n", "must be positive"),
    ("[other]\niterations = 3\n", "no [iov-outdoor] table"),
    ("[iov-outdoor\n", "not valid TOML"),
    ("[iov-outdoor]\nbased_on = 'a'\n[a]\nbased_on = 'iov-outdoor'\n", "cycle: iov-outdoor -> a -> iov-outdoor"),
    ("[iov-outdoor]\nbased_on = 3\n", "based_on = 3 must name a table"),
    ("[iov-outdoor]\nbased_on = 'nope'\n", "no [nope] table"),
])
def test_bad_budget_files(tmp_path, text, msg):
    b = tmp_path / "b.toml"
    b.write_text(text)
    with pytest.raises(BudgetError, match=msg.replace("[", r"\[").replace("(", r"\(")):
        load_budgets(b, "iov-outdoor")
    p = hil_cli("run", "--scenario", "iov-outdoor", "--budgets", b)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and msg in p.stderr


@pytest.mark.parametrize("spec, msg", [
    ("drop=1.5", "a probability must be in [0, 1]"),
    ("jitter=3", "unknown fault kind 'jitter'"),
    ("drop", "expected KIND=VALUE"),
    ("corrupt=x", "not a number"),
    ("burst=2.5", "a whole number of groups"),
    ("delay=-1", "must be a finite number >= 0"),
])
def test_bad_fault_specs(spec, msg):
    with pytest.raises(FaultSpecError, match=msg.replace("[", r"\[")):
        FaultSpec.parse(spec)
    p = hil_cli("run", "--scenario", "iov-outdoor", "--budgets", BUDGETS, "--faults", spec)
    assert p.returncode == 2 and msg in p.stderr


def test_a_table_based_on_another_changes_only_what_it_names():
    vm = load_budgets(BUDGETS, "iov-outdoor-vm")
    assert vm["solve_latency_ms"] > SHIPPED["solve_latency_ms"]
    assert {k: v for k, v in vm.items() if k != "solve_latency_ms"} == \
        {k: v for k, v in SHIPPED.items() if k != "solve_latency_ms"}


def test_unknown_scenario_and_missing_log_exit_2(tmp_path):
    assert hil_cli("run", "--scenario", "nope", "--budgets", BUDGETS).returncode == 2
    p = hil_cli("run", "--log", tmp_path / "x.csv", "--budgets", BUDGETS)
    assert p.returncode == 2 and "no such file" in p.stderr


@pytest.mark.parametrize("args, msg", [
    (["--interface", "socketcan"], "not of the in-process reference"),
    (["--dut", "process", "--interface", "socketcan"], "both an interface and a channel"),
    (["--dut", "process", "--interface", "virtual", "--channel", "x"], "does not cross processes"),
    (["--start-timeout", "60"], "the start wait of --dut process or --dut command"),
    (["--dut", "process", "--start-timeout", "0"], "must be a positive number of seconds, not 0"),
    (["--dut", "process", "--start-timeout", "nan"], "must be a positive number of seconds, not nan"),
    (["--dut", "process", "--start-timeout", "-5"], "must be a positive number of seconds, not -5"),
])
def test_bus_options_that_cannot_work_exit_2(args, msg):
    p = hil_cli("run", "--scenario", "iov-outdoor", "--budgets", BUDGETS, *args)
    assert p.returncode == 2 and msg in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


@pytest.mark.parametrize("args, msg", [
    (["--seed", "-5"], "--seed must be a whole number at least 0, not -5"),
    (["--report", "/etc/hostname/r.json"], "--report /etc/hostname/r.json: /etc/hostname is not a directory"),
    (["--junit", "/"], "--junit /: is a directory"),
])
def test_a_bad_seed_or_report_path_is_one_line_before_the_run(args, msg):
    """Before: --seed -5 died in numpy's ValueError, and --report to an unwritable path after the run,
    with no verdict printed."""
    p = hil_cli("run", "--scenario", "iov-outdoor", "--budgets", BUDGETS, *args)
    assert p.returncode == 2 and msg in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert p.stdout == ""


def test_an_availability_beyond_any_timer_is_refused(tmp_path):
    """Before: availability_s = 1e12 reached threading's timer: OverflowError, and exit 0."""
    path = tmp_path / "b.toml"
    path.write_text("[iov-outdoor]\navailability_s = 1e12\nhorizontal_error_m = 100\n")
    with pytest.raises(BudgetError, match="availability_s = 1000000000000.0 is longer than any run waits"):
        load_budgets(path, "iov-outdoor")


@pytest.mark.parametrize("text,msg", [
    ("[x]\niterations = 20\n", "[x] has no accuracy limit"),
    ("horizontal_error_m = 5\n[x]\nhorizontal_error_m = 100\n", "horizontal_error_m = 5 is outside any table"),
])
def test_a_budget_table_must_hold_the_answer_and_every_key_belongs_to_a_table(tmp_path, text, msg):
    """Before: a table without any accuracy limit passed a device answering anything, and a key
    above every table was ignored."""
    path = tmp_path / "b.toml"
    path.write_text(text)
    with pytest.raises(BudgetError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        load_budgets(path, "x")


@pytest.fixture(scope="module")
def outdoor_run():
    return run(ReferenceDut(False), load_budgets(BUDGETS, "iov-outdoor"), scenario="iov-outdoor", seed=1)


@pytest.mark.parametrize("code,allowed,passed", [(0, False, True), (1, False, False), (2, False, False),
                                                 (3, True, True), (-2, True, False)])
def test_the_status_check_passes_a_converged_fix_only(outdoor_run, code, allowed, passed):
    """Before: any status >= 0 (iteration cap, ambiguous, damping limit) passed, while the table
    printed 'limit 0'."""
    from firmware_ref.status import Status
    report = copy.deepcopy(outdoor_run)
    report.stats.update(status_code=code, status=Status(code).name.lower())
    budgets = {**load_budgets(BUDGETS, "iov-outdoor"), **({"allow_not_converged": True} if allowed else {})}
    evaluate(report, budgets, "reference", 0)
    check = next(c for c in report.checks if c.name == "status")
    assert check.passed is passed and (passed or check.reason)


def test_a_command_device_s_children_end_with_it(tmp_path):
    """Before: stop() ended only the direct child; a wrapper script's children survived the run."""
    import os

    from hil.dut import end_process
    pid_file = tmp_path / "child.pid"
    proc = subprocess.Popen(["sh", "-c", f"sleep 300 & echo $! > {pid_file}; wait"], start_new_session=True)
    for _ in range(100):
        if pid_file.exists() and pid_file.read_text().strip():
            break
        threading.Event().wait(0.05)
    child = int(pid_file.read_text())
    os.kill(child, 0)                       # alive
    end_process(proc, grace_s=5, group=True)
    for _ in range(100):
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        try:
            os.waitpid(child, os.WNOHANG)   # not our child: only its exit is awaited here
        except ChildProcessError:
            pass
        threading.Event().wait(0.05)
    with pytest.raises(ProcessLookupError):
        os.kill(child, 0)


def test_command_device_is_started_probed_and_stopped(tmp_path):
    """--dut command with a program on a bus shared between processes (here ssp-node on a
    python-can-remote server on 127.0.0.1): the harness starts it, waits for its answer to
    CTRL_SOLVE, runs, stops it; the reference node beside it on the same frames gives the same fix."""
    import socket

    from hil.dut import CommandDut, _wait_port, end_process

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", f"cmd-{port}", "-H",
                               "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert _wait_port(port, 20.0)
        url = f"ws://127.0.0.1:{port}/"
        dut = CommandDut(f"{sys.executable} -m firmware_ref.can.cli --interface remote --channel {{channel}}",
                         "remote", url, start_timeout_s=120)
        r = run(dut, {"availability_s": 30, "allow_integrity_fail": True, "reference_agreement_m": 1e-3},
                scenario="iov-outdoor")
        assert dut.proc is None                      # stopped after the run
        assert r.verdict == "pass", r.as_dict()
        assert r.stats["reference_agreement_m"] == 0.0 and r.stats["reference"]["status"] == "converged"
        bad = CommandDut(f"{sys.executable} -c 'import sys; sys.exit(3)'", "remote", url, start_timeout_s=30)
        with pytest.raises(Exception, match="exited with 3"):
            bad.start()
        # ssp-hil's --start-timeout is the wait that runs out on a program that never answers
        mute = hil_cli("run", "--scenario", "iov-outdoor", "--budgets", BUDGETS, "--dut", "command",
                       "--dut-cmd", f"{sys.executable} -c 'import time; time.sleep(60)'",
                       "--interface", "remote", "--channel", url, "--start-timeout", "1.5")
        assert mute.returncode == 2 and "did not answer CTRL_SOLVE within 1.5 s" in mute.stderr, mute.stderr
    finally:
        end_process(server)
    p = hil_cli("run", "--scenario", "iov-outdoor", "--budgets", BUDGETS, "--dut", "command")
    assert p.returncode == 2 and "--interface and --channel" in p.stderr


def test_a_log_without_truth_says_so_not_no_estimate(tmp_path):
    """Before: 'horizontal_error_m not measured (no estimate)' though there was an estimate."""
    log = tmp_path / "iov-outdoor.csv"
    log.write_text((ROOT / "examples" / "iov-outdoor.csv").read_text())
    r = run(ReferenceDut(False), load_budgets(BUDGETS, "iov-outdoor"), log=log)
    check = next(c for c in r.checks if c.name == "horizontal_error_m")
    assert r.stats["status"] == "converged" and not check.passed
    assert "no truth to measure it against: no LOG.truth.json beside the log" in check.reason
