"""The command line: one-line errors with exit code 2, and nothing half-written left behind."""

from __future__ import annotations

import subprocess
import sys

import pytest

from thermalbench import __version__
from thermalbench.cli import main
from thermalbench.errors import ConfigError, SynthError
from thermalbench.synth import SynthConfig, synthesize
from thermalbench.synth import generate as generate_mod
from thermalbench.synth.recorder import Recorder

from .helpers import REPO

TINY = ["--duration", "1", "--width", "64", "--height", "48", "--jobs", "1"]


def _no_recording(out):
    names = {p.name for p in out.iterdir()} if out.exists() else set()
    return not names & {"recording.bag", "recording", "recording.mcap", "truth"}


@pytest.mark.parametrize("args, match", [
    (["--format", "bag"], "unknown format 'bag'"),
    (["--duration", "0"], r"duration must be in \(0, 3600\]"),
    (["--duration", "-5"], r"duration must be in \(0, 3600\]"),
    (["--width", "65", "--height", "48"], "width must be even, got 65"),
    (["--width", "64", "--height", "47"], "height must be even, got 47"),
    (["--time-of-day", "dusk"], "unknown time of day 'dusk'"),
    (["--jobs", "0"], "--jobs must be >= 1"),
    (["--block-spacing", "20"], r"block_spacing_m must be in \[30, 200\] metres \(or unset\), got 20.0"),
    (["--duration", "soon"], "argument --duration: invalid float value"),
    (["--scene", "moon"], r"unknown scene 'moon' \(choose one of: city, canyon, open_road, sparse, hill\)"),
    (["--scene", "hill", "--turns", "both"], "the 'hill' scene is one straight road"),
])
def test_bad_options_give_one_line_and_exit_2(tmp_path, capsys, args, match):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) if "soon" in args else _nullcontext():
        rc = main(["synth", str(out), *args])
        assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    import re

    assert re.search(match, err), err
    assert _no_recording(out)


class _nullcontext:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_unwritable_output_is_an_error(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["synth", str(blocker / "out"), *TINY]) == 2
    err = capsys.readouterr().err
    assert "cannot write to" in err and str(blocker / "out") in err


def test_existing_recording_needs_overwrite(tmp_path, capsys):
    assert main(["-q", "synth", str(tmp_path), *TINY]) == 0
    assert main(["-q", "synth", str(tmp_path), *TINY]) == 2
    assert "already holds a recording" in capsys.readouterr().err
    assert main(["-q", "synth", str(tmp_path), *TINY, "--overwrite"]) == 0


def test_summary_printed(tmp_path, capsys):
    assert main(["synth", str(tmp_path), "--format", "mcap", *TINY]) == 0
    out = capsys.readouterr().out
    for word in ("recording.mcap", "/magnity/image_raw", "/rslidar_points", "/gnss/fix", "rate Hz", "MB", "took"):
        assert word in out


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "mcap"])
def test_failure_mid_write_leaves_nothing_that_looks_complete(tmp_path, monkeypatch, fmt):
    real_write = Recorder.write
    calls = {"n": 0}

    def failing_write(self, topic, record_ns, msg):
        calls["n"] += 1
        if calls["n"] == 20:
            raise OSError(28, "No space left on device")
        return real_write(self, topic, record_ns, msg)

    monkeypatch.setattr(Recorder, "write", failing_write)
    with pytest.raises(SynthError, match="No space left on device"):
        synthesize(tmp_path, SynthConfig(format=fmt, duration_s=1.0, width=64, height=48))
    assert _no_recording(tmp_path)
    assert not any(p.name.endswith(".partial") for p in tmp_path.iterdir())


def test_config_validation_is_typed(tmp_path):
    with pytest.raises(ConfigError, match="seed must be >= 0"):
        SynthConfig(seed=-1)
    with pytest.raises(ConfigError, match="thermal_drop_prob must be in"):
        SynthConfig(thermal_drop_prob=0.9)
    with pytest.raises(SynthError, match="jobs must be >= 1"):
        generate_mod.synthesize(tmp_path / "never", SynthConfig(duration_s=1), jobs=0)
    assert not (tmp_path / "never").exists()


def test_version_and_help():
    res = subprocess.run([sys.executable, "-m", "thermalbench", "--version"], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == f"thermalbench {__version__}"
    res = subprocess.run([sys.executable, "-m", "thermalbench", "synth", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--time-of-day" in res.stdout


def test_importing_thermalbench_never_imports_torch():
    code = ("import sys, thermalbench, thermalbench.synth, thermalbench.dataset, thermalbench.cli, thermalbench.harness.score, "
            "thermalbench.harness.leaderboard, thermalbench.metrics; "
            "print('torch' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "False"


def _verbs():
    import argparse

    from thermalbench.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser, sub.choices


def test_every_option_of_every_verb_has_help_and_shows_its_default():
    import argparse

    parser, verbs = _verbs()
    assert len(verbs) >= 18
    for name, sp in verbs.items():
        text = sp.format_help()
        for a in sp._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            what = f"{name} {'/'.join(a.option_strings) or a.dest}"
            assert a.help, f"{what}: no help text"
            if a.default not in (None, False, argparse.SUPPRESS) and not isinstance(a.default, list):
                formatter = sp._get_formatter()
                shown = formatter._get_help_string(a) % {"default": a.default}
                assert "default" in shown.lower(), f"{what}: its default {a.default!r} is not shown"
                assert "default" in " ".join(text.split()).lower()


def test_the_readme_command_block_matches_the_parser():
    # each synopsis line `thermalbench VERB ...` of the README names a verb, and every --option it shows is an option
    # of that verb; and every verb is in the README (the block had drifted from the CLI before)
    import argparse
    import re


    _, verbs = _verbs()
    readme = (REPO / "README.md").read_text()
    lines = [ln.strip() for ln in readme.splitlines() if ln.strip().startswith("thermalbench ")]
    assert len(lines) >= 15
    seen = set()
    for ln in lines:
        words = ln.split("#")[0].split()
        if words[1].startswith("-"):
            continue  # thermalbench --help
        verb = words[1]
        assert verb in verbs, f"README: {verb!r} is not a verb"
        seen.add(verb)
        nested = [p for a in verbs[verb]._actions if isinstance(a, argparse._SubParsersAction)
                  for p in a.choices.values()]  # a verb with verbs of its own (admin add-team)
        known = {o for p in [verbs[verb], *nested] for a in p._actions for o in a.option_strings}
        for flag in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", ln):
            assert flag in known, f"README: {verb} has no option {flag}"
    assert seen == set(verbs), f"verbs missing from the README: {sorted(set(verbs) - seen)}"


def test_the_quickstart_commands_parse():
    # docs/quickstart.md's commands are copied by new users as they stand: each must parse (verb, options, values)
    import shlex

    from thermalbench.cli import build_parser


    parser = build_parser()
    text = (REPO / "docs" / "quickstart.md").read_text()
    commands = [ln.strip() for ln in text.splitlines() if ln.startswith("    thermalbench ")]
    assert len(commands) >= 12
    for cmd in commands:
        try:
            parser.parse_args(shlex.split(cmd)[1:])
        except SystemExit as exc:  # argparse's way of refusing
            raise AssertionError(f"docs/quickstart.md: {cmd!r} does not parse") from exc
