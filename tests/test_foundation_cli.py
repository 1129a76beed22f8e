"""The command line: help everywhere, one-line errors, exit codes."""

from __future__ import annotations

import json

from conftest import assert_one_line_error, run_rig

from rig.cli import build_parser


def _subcommands() -> list[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


def test_help_lists_commands():
    proc = run_rig("--help", check=True)
    for name in _subcommands():
        assert name in proc.stdout
    assert "plan" in proc.stdout


def test_every_command_has_help():
    # In-process: one subprocess per command would cost seconds for nothing more.
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    for name, sub in action.choices.items():
        text = sub.format_help()
        assert text.startswith("usage: rig " + name), name
        assert sub.description and len(sub.description) > 20, f"{name}: no description"
        assert "--json" in text and "--debug" in text, name


def test_unknown_command_is_one_line_exit_2():
    assert_one_line_error(run_rig("frobnicate"), 2, "frobnicate")


def test_missing_input_file_is_one_line_exit_2(tmp_path):
    proc = run_rig("plan", tmp_path / "missing.json", "--out", tmp_path / "x.json")
    assert_one_line_error(proc, 2, "missing.json")
    assert not (tmp_path / "x.json").exists()


def test_bad_argument_is_one_line_exit_2(tmp_path):
    proc = run_rig("plan", "x.json", "--out", tmp_path / "p.json", "--time-limit", "-3")
    assert_one_line_error(proc, 2, "time-limit")


def test_missing_required_option(tmp_path):
    assert_one_line_error(run_rig("plan", "x.json"), 2, "--out")


def test_format_error_names_file_and_field(tmp_path):
    inst = tmp_path / "inst.json"
    inst.write_text(json.dumps({"format": "rig-coverage-instance", "version": 1,
                                "room": {"min": [0, 0, 0], "max": [4, 4]}}))
    proc = run_rig("plan", inst, "--out", tmp_path / "p.json")
    assert_one_line_error(proc, 2, "inst.json", "room.max", "expected a list of 3 numbers")


def test_existing_output_untouched_when_command_fails(tmp_path):
    out = tmp_path / "plan.json"
    out.write_text("precious")
    inst = tmp_path / "inst.json"
    inst.write_text("{ not json")
    proc = run_rig("plan", inst, "--out", out)
    assert_one_line_error(proc, 2, "invalid JSON")
    assert out.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inst.json", "plan.json"]


def test_debug_shows_traceback(tmp_path):
    proc = run_rig("--debug", "plan", tmp_path / "missing.json", "--out", tmp_path / "x.json")
    assert proc.returncode != 0
    assert "Traceback" in proc.stderr


def test_json_flag_accepted_before_and_after_command():
    # Both positions parse (the common options are shared by every subparser).
    parser = build_parser()
    a = parser.parse_args(["--json", "plan", "i.json", "--out", "o.json"])
    b = parser.parse_args(["plan", "i.json", "--out", "o.json", "--json"])
    assert a.json and b.json
