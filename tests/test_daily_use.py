"""Daily use: the progress bar (progress=bar|lines|off|auto) and Weights & Biases
logging (wandb=true), through run.main in-process on the point env. W&B is a fake
module in sys.modules that records init / log / finish."""

import json
import os
import re
import signal
import sys
import types

import pytest
from test_nan import FAST, inject_nan

from jbtd3 import logio
from jbtd3 import run as run_mod

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def frames(text):
    """Terminal output as the lines it drew (escape codes removed)."""
    return [x for x in re.split(r"[\r\n]", ANSI.sub("", text)) if x.strip()]


def test_progress_bar_shows_steps_rate_eta_eval_beta(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "100")
    inject_nan(monkeypatch, seed=1, call=3, when="before")  # a warning while the bar is live
    out = tmp_path / "run"
    rc = run_mod.main([*FAST, "seeds=3", "checkpoint_every=1", "progress=bar", f"out={out}"])
    text = capsys.readouterr()
    assert rc == 0, text.err
    lines = frames(text.out)

    # the bar advanced after every training chunk, to the end
    done = {int(m.group(1).replace(",", "")) for ln in lines
            if (m := re.search(r"([\d,]+)/3,000 steps", ln))}
    assert {500, 1000, 1500, 2000, 2500, 3000} <= done
    last = [ln for ln in lines if "3,000/3,000 steps" in ln][-1]
    assert re.search(r"3,000/3,000 steps  [\d,]+ steps/s  eta 0:00:00$", last.strip()), last
    # eval mean +- std over the seeds that stayed finite (0 and 2), and their beta
    rows = [r for r in logio.read_metrics(out) if r["env_step"] == 3000 and r["seed"] != 1]
    summary = json.loads((out / "summary.json").read_text())
    ret = [r["eval_return"] for r in rows]
    mean, std = sum(ret) / 2, abs(ret[0] - ret[1]) / 2
    beta = (summary["final_beta"][0] + summary["final_beta"][2]) / 2
    stats = [ln for ln in lines if ln.startswith("eval ")][-1]
    assert stats.startswith(f"eval {mean:.2f} +- {std:.2f} (step 3,000)  beta {beta:.3f}"), stats

    # the warning is printed whole on a line of its own, above the bar, not on stderr
    warned = [ln for ln in lines if "warning" in ln]
    assert len(warned) == 1, warned
    assert warned[0].startswith("jbtd3: warning: seed 1 produced non-finite")
    assert warned[0].rstrip().endswith("checkpoint_last_finite")
    assert "warning" not in text.err
    # no plain progress lines; the final summary as before
    assert not any(ln.startswith("step ") for ln in lines)
    assert "Table 1 (btd3, point, 3,000 steps, 3 seeds)" in text.out
    assert "over the 2 finite seeds" in text.out


class FakeWandb:
    """Records wandb.init / run.log / run.finish; optionally sends a Ctrl-C at
    the first log (the run is mid-training then)."""

    def __init__(self, ctrl_c=False):
        self.calls, self.ctrl_c = [], ctrl_c
        self.summary = {}
        self.id = "fake-id"

    def module(self):
        mod = types.ModuleType("wandb")
        mod.init = lambda **kw: self.calls.append(("init", kw)) or self
        return mod

    def log(self, data, step=None):
        self.calls.append(("log", data, step))
        if self.ctrl_c and len(self.calls) == 2:
            os.kill(os.getpid(), signal.SIGINT)

    def finish(self, exit_code=None):
        self.calls.append(("finish", exit_code))


@pytest.mark.parametrize("ctrl_c", [False, True])
def test_wandb_logs_what_tensorboard_gets(tmp_path, monkeypatch, capsys, ctrl_c):
    fake = FakeWandb(ctrl_c)
    monkeypatch.setitem(sys.modules, "wandb", fake.module())
    out = tmp_path / "run"
    rc = run_mod.main([*FAST, "seeds=2", "wandb=true", "wandb_project=proj",
                       "progress=off", f"out={out}"])
    text = capsys.readouterr()
    assert rc == (130 if ctrl_c else 0), text.err

    kinds = [c[0] for c in fake.calls]
    assert kinds[0] == "init" and kinds[-1] == "finish" and kinds.count("finish") == 1
    # an interrupted run is marked with its exit status, a finished one as a success
    assert kinds.count("init") == 1 and fake.calls[-1] == ("finish", 130 if ctrl_c else None)
    init = fake.calls[0][1]
    assert init["project"] == "proj" and init["entity"] is None and init["name"] == "run"
    assert init["dir"] == str(out)
    assert json.loads(json.dumps(init["config"])) == json.loads((out / "config.json").read_text())
    assert (out / "wandb_id.txt").read_text().strip() == "fake-id"

    # one log per evaluation, step = env steps, the finite scalars of metrics.jsonl
    logs = [(c[2], c[1]) for c in fake.calls if c[0] == "log"]
    rows = logio.read_metrics(out)
    steps = sorted({r["env_step"] for r in rows})
    assert [s for s, _ in logs] == steps
    for step, data in logs:
        want = {f"seed{r['seed']}/{k}": v for r in rows if r["env_step"] == step
                for k, v in r.items() if k not in ("seed", "env_step") and v == v}
        assert data == want
    assert {"seed0/eval_return", "seed1/eval_return"} <= set(logs[0][1])
    summary = json.loads((out / "summary.json").read_text())
    assert fake.summary["table1_mean"] == summary["table1_mean"]
    if ctrl_c:
        assert summary["interrupted"] and len(logs) < 7
    else:  # progress=off: no per-chunk lines, no bar; the summary as before
        assert len(logs) == 7
        assert {"seed0/critic_loss", "seed1/beta", "seed1/q_mean"} <= set(logs[-1][1])
        assert not any(ln.startswith("step ") or "━" in ln for ln in text.out.splitlines())
        assert "Table 1" in text.out


def test_wandb_missing_is_one_line_exit_2_before_anything(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "wandb", None)  # `import wandb` raises ImportError
    import jbtd3.train

    monkeypatch.setattr(jbtd3.train, "make_train", lambda *a: pytest.fail("compiled"))
    out = tmp_path / "run"
    assert run_mod.main(["env=point", "wandb=true", f"out={out}"]) == 2
    text = capsys.readouterr()
    assert text.err == ("jbtd3: error: wandb=true needs the wandb package "
                        "(pip install wandb)\n")
    assert text.out == "" and not out.exists()


def test_wandb_init_failure_is_one_line_and_leaves_no_folder(tmp_path, monkeypatch, capsys):
    mod = types.ModuleType("wandb")

    def init(**kw):
        raise RuntimeError("api_key not configured (no-tty)\nmore detail")

    mod.init = init
    monkeypatch.setitem(sys.modules, "wandb", mod)
    out = tmp_path / "run"
    assert run_mod.main(["env=point", "wandb=true", f"out={out}"]) == 2
    err = capsys.readouterr().err
    assert err == "jbtd3: error: wandb.init failed: api_key not configured (no-tty)\n"
    assert not out.exists()
