"""The terminal progress (jbtd3.progress.Reporter): what a line shows."""

from jbtd3.progress import Reporter, clock


def test_clock():
    assert clock(0) == "0:00:00" and clock(3725.4) == "1:02:05" and clock(-3) == "0:00:00"


def test_lines_show_the_rate_or_a_dash_when_no_call_trained(capsys):
    r = Reporter("lines", total_steps=2000, done_steps=0)
    r.chunk(1000, 512.0, 2.0, (1000, 3.5, 0.25), 0.4, last=False)
    r.chunk(1500, 600.0, 1.0, None, 0.4, last=False)  # no evaluation: no line
    r.chunk(2000, None, 0.0, (2000, 4.0, 0.5), 0.5, last=True)  # evaluation calls only
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2, lines
    assert lines[0].split() == ["step", "1,000", "eval", "3.50", "+-", "0.25", "beta", "0.400",
                                "512", "steps/s", "eta", "2", "s"]
    assert "  - steps/s" in lines[1] and "0.000" not in lines[1]


def test_off_prints_nothing(capsys):
    r = Reporter("off", total_steps=10, done_steps=0)
    r.chunk(10, None, 0.0, (10, 1.0, 0.0), 0.5, last=True)
    r.stop()
    assert capsys.readouterr().out == ""


def test_bar_draws_the_rate_or_a_dash(capsys):
    r = Reporter("bar", total_steps=2000, done_steps=1000)
    r.chunk(2000, None, 0.0, (2000, 4.0, 0.5), 0.5, last=True)
    r.note("a note above the bar")
    r.stop()
    out = capsys.readouterr().out
    assert "2,000/2,000 steps  - steps/s" in out and "a note above the bar" in out


def test_lines_skip_step_0_and_at_most_one_line_per_interval_but_the_last(capsys):
    r = Reporter("lines", total_steps=3000, done_steps=0)
    r.chunk(0, None, 9.0, (0, 1.0, 0.0), 0.5, last=False)  # the untrained policy's: no line
    r.chunk(1000, 100.0, 2.0, (1000, 2.0, 0.0), 0.5, last=False)
    r.chunk(2000, 100.0, 1.0, (2000, 3.0, 0.0), 0.5, last=False)  # < 5 s later: no line
    r.chunk(3000, 100.0, 0.0, (3000, 4.0, 0.0), 0.5, last=True)  # the last: always
    steps = [x.split()[1] for x in capsys.readouterr().out.splitlines()]
    assert steps == ["1,000", "3,000"]


def test_auto_is_lines_off_a_terminal_and_bar_on_one(capsys, monkeypatch):
    import sys

    r = Reporter("auto", total_steps=10, done_steps=0)
    assert r.mode == "lines" and r.bar is None
    monkeypatch.setattr(sys.stdout, "isatty", lambda: True, raising=False)
    r = Reporter("auto", total_steps=10, done_steps=0)
    assert r.mode == "bar" and r.bar is not None
    r.stop()


def test_warnings_go_to_stderr_and_notes_to_stdout_without_a_bar(capsys):
    r = Reporter("lines", total_steps=10, done_steps=0)
    r.warn("a warning")
    r.note("a note")
    got = capsys.readouterr()
    assert got.err == "a warning\n" and got.out == "a note\n"
    b = Reporter("bar", total_steps=10, done_steps=0)
    b.warn("above the bar")  # through the bar's console (stdout)
    assert "above the bar" in capsys.readouterr().out
    b.stop()
    capsys.readouterr()
    b.warn("after the bar")  # the bar is gone: stderr again
    assert capsys.readouterr().err == "after the bar\n"


def test_bar_shows_total_rate_eta_evaluation_and_elapsed(capsys):
    import time

    r = Reporter("bar", total_steps=2000, done_steps=0)
    r.t0 = time.perf_counter() - 65.0  # started 65 s ago
    r.chunk(1500, 750.0, 3725.0, (1000, 4.0, 0.5), 0.25, last=False)
    r.stop()
    out = capsys.readouterr().out
    assert "1,500/2,000 steps  750 steps/s  eta 1:02:05" in out
    assert "eval 4.00 +- 0.50 (step 1,000)  beta 0.250  elapsed 0:01:0" in out  # 0:01:05
