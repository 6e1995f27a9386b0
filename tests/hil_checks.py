"""What every fault-injection run must account for, on any bus (tests/test_hil.py, tests/vcan)."""

ALL_FAULTS = "drop=0.04,dup=0.04,reorder=0.04,corrupt=0.04,delay=0.2,burst=8"


def assert_fault_accounting(stats: dict, kind: str = "all") -> None:
    """Nothing lost silently: every measurement sent was accepted, rejected or counted dropped;
    every corrupted and duplicated group detected; drops counted one for one."""
    inj, det = stats["faults_injected"], stats["faults_detected"]
    assert sum(inj.values()) > 0
    assert stats["measurements_sent"] == (stats["measurements_accepted"] + stats["measurements_rejected"]
                                          + stats["measurements_dropped"])
    assert det["corrupt"] == inj.get("corrupt", 0)
    assert det["dup"] == inj.get("dup", 0)
    if kind in ("drop", "burst"):
        assert stats["measurements_dropped"] == inj.get(kind, 0)
    if kind == "reorder":
        assert 0 < det["reorder"] <= inj["reorder"]
