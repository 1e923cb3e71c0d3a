"""The CLI: every command has --help with an example; errors print one message without a traceback."""

import subprocess
import sys

import pytest

from parceldata.cli import COMMANDS, build_parser, main


@pytest.mark.parametrize("name", [c for c, _ in COMMANDS])
def test_every_command_has_help_with_an_example(name, capsys):
    with pytest.raises(SystemExit) as e:
        main([name, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "example:" in out and f"parceldata {name}" in out.split("example:")[1]


def test_python_dash_m_and_version():
    r = subprocess.run([sys.executable, "-m", "parceldata", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("parceldata ")


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_user_error_has_no_traceback_unless_debug(tmp_path):
    args = [sys.executable, "-m", "parceldata", "validate", str(tmp_path / "missing")]
    r = subprocess.run(args, capture_output=True, text=True)
    assert r.returncode == 1 and "Traceback" not in r.stderr and "missing" in r.stderr
    r = subprocess.run([sys.executable, "-m", "parceldata", "export", str(tmp_path / "missing"), "--format", "coco",
                        "--out", str(tmp_path / "o.json"), "--debug"], capture_output=True, text=True)
    assert r.returncode == 1 and "Traceback" in r.stderr


def test_parcel_data_imports_no_other_top_level_package():
    code = ("import sys, parceldata, parceldata.io, parceldata.validate, parceldata.datasets, parceldata.cli; "
            "parceldata.cli.build_parser(); "
            "bad = [m for m in ('synth', 'eval', 'models', 'pybullet', 'rerun') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_parser_builds():
    assert build_parser().prog == "parceldata"
