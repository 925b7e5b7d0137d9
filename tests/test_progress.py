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
