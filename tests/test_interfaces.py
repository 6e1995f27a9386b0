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


def test_progress_is_rewritten_on_a_terminal_and_one_line_an_update_elsewhere():
    import io

    from host_tools.progress import progress_line

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    log, tty = io.StringIO(), Terminal()
    for k in (1, 2):
        progress_line(f"{k}/2 chunks   ", log, final=k == 2)
        progress_line(f"{k}/2 chunks   ", tty, final=k == 2)
    assert log.getvalue() == "1/2 chunks\n2/2 chunks\n"
    assert tty.getvalue() == "\r1/2 chunks   \r2/2 chunks   \n"
