"""Progress reads well where it goes: a terminal gets a redrawn bar with an ETA, a log file one line
per stage and no carriage returns."""

from __future__ import annotations

import io

import pytest

from polysim.util.progress import Progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _run(progress: Progress) -> None:
    with progress.stage("planes"):
        pass
    with progress.stage("polytopes"):
        for i in range(5):
            progress.bar(i, 10, "object")
        progress.bar(10, 10, "object")
    progress.message("  warning  something")


def test_a_log_file_gets_one_line_per_stage_and_no_redraws():
    log = io.StringIO()
    _run(Progress(stream=log))
    text = log.getvalue()
    assert "\r" not in text and "ETA" not in text
    lines = text.splitlines()
    assert [line.split(" done in ")[0] for line in lines[:2]] == ["[planes]", "[polytopes]"]
    assert lines[2] == "  warning  something" and len(lines) == 3


def test_a_terminal_gets_a_bar_with_an_eta():
    tty = _Terminal()
    progress = Progress(stream=tty)
    assert progress.tty
    _run(progress)
    text = tty.getvalue()
    assert text.count("\r") == 6 and "[polytopes] ..." in text
    redraws = text.split("\r")[2:6]  # done = 1..4 of 10: an estimate of the time left
    assert all(" ETA " in r for r in redraws) and " ETA " not in text.split("\r")[1]  # none before the first step
    assert "10/10" in text and text.count("\n") == 4 + 1 + 1  # stage starts/ends, the bar's end, the warning


def test_quiet_prints_nothing_but_keeps_timings():
    out = _Terminal()
    progress = Progress(quiet=True, stream=out)
    _run(progress)
    assert out.getvalue() == "" and set(progress.timings) == {"planes", "polytopes"}


def test_demo_lists_no_dead_overwrite_flag(capsys):
    from polysim.cli import main

    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    assert "--overwrite" not in capsys.readouterr().out  # the demo always replaces its own folder


@pytest.mark.slow
def test_a_logged_reconstruction_has_no_redraws_and_ends_with_how_to_view_it(tmp_path, capsys):
    from polysim.cli import main
    from polysim.commands.demo import demo_input

    out = tmp_path / "out"
    assert main(["reconstruct", str(demo_input()), "-o", str(out), "--formats", "mjcf", "--no-preview", "--no-check"]) == 0
    captured = capsys.readouterr()  # stderr is not a terminal here, as in a CI log
    assert "\r" not in captured.err and captured.err.count("[polytopes] done in") == 1
    assert all(line.startswith("[") and " done in " in line for line in captured.err.splitlines())
    assert captured.out.rstrip().splitlines()[-1] == f"view it: python -m mujoco.viewer --mjcf {out / 'l_bracket_scan.scene.xml'}"
