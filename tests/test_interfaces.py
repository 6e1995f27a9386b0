"""What users expect of every command: ``--version`` names the tool, the package and the numba and
numpy it runs on, and exits 0."""

import importlib

import pytest

import firmware_ref

ENTRY_POINTS = ["firmware_ref.cli", "host_tools.cli", "firmware_ref.can.cli", "hil.cli", "host_tools.vectors_cli",
                "host_tools.campaign.cli", "hil.vcan_vm"]


@pytest.mark.parametrize("module", ENTRY_POINTS)
def test_every_command_has_a_version(module, capsys):
    main = importlib.import_module(module).main
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert f"(pulsar-ssp-ref) {firmware_ref.__version__}" in out and "numba " in out and "numpy " in out
