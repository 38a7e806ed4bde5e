"""Status lines: the training callback, the CLI at --verbose 1, the heartbeat thread."""

from __future__ import annotations

import io
import re
import time
from types import SimpleNamespace

import pytest

from sb3_blocks.train import main
from sb3_blocks.training.progress import Heartbeat, ProgressCallback, format_duration
from tests.training.helpers import ENV1, cli_args

LINE = re.compile(
    r"^\[sb3_blocks\.train\] step (\d+)/300 \((\d+)%\)  (\d+) steps/s  episodes (\d+)  "
    r"success (?:([\d.]+) \(last (\d+)\)|- \(no episode finished in this stage\))  stage (.+)  ETA (\S+)$"
)


def test_format_duration():
    assert [format_duration(s) for s in (0, 7, 115, 3725)] == ["0s", "7s", "1m55s", "1h02m05s"]


def test_cli_prints_flushed_status_lines_at_the_default_verbosity(tmp_path, capsys):
    argv = cli_args(tmp_path, "--env", ENV1, "-n", "300", "--eval-freq", "300", "--eval-episodes", "1")
    assert main([*argv, "--verbose", "1", "--progress-interval", "0"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if " steps/s " in line]
    parsed = [LINE.match(line) for line in lines]
    assert all(parsed), [line for line, m in zip(lines, parsed) if not m][:3]
    steps = [int(m.group(1)) for m in parsed]
    assert steps == list(range(1, 301))  # interval 0: one line per env step
    last = parsed[-1]
    assert last.group(2) == "100" and last.group(8) == "0s"
    assert int(last.group(4)) == 6 and last.group(6) == "6"  # 300 steps of 50-step episodes
    assert last.group(7) == f"0 ({ENV1})"
    assert parsed[0].group(5) is None and parsed[49].group(6) == "1"  # the first episode ends at step 50
    assert any(int(m.group(3)) > 0 for m in parsed)


def test_default_interval_prints_nothing_in_a_short_run_and_verbose_0_nothing_at_all(tmp_path, capsys):
    assert main([*cli_args(tmp_path, "--env", ENV1, "-n", "200"), "--verbose", "1"]) == 0
    out = capsys.readouterr().out
    assert " steps/s " not in out and "done at step 200" in out
    assert main(cli_args(tmp_path, "--env", ENV1, "-n", "200", "--progress-interval", "0")) == 0
    assert capsys.readouterr().out == ""


def fake_model(num_timesteps: int = 0, episodes: int = 0) -> SimpleNamespace:
    return SimpleNamespace(num_timesteps=num_timesteps, _episode_num=episodes, get_env=lambda: None, logger=None)


def test_rolling_success_window_rate_eta_and_stage_reset():
    stage = ["0 (one)"]
    out = io.StringIO()
    callback = ProgressCallback(1000, interval=3600, stage=lambda: stage[0], window=3, file=out)
    model = fake_model(num_timesteps=100, episodes=7)  # e.g. a resumed run
    callback.init_callback(model)
    callback.on_training_start({}, {})
    for step, success in enumerate([1.0, 0.0, 1.0, 1.0], start=1):
        model.num_timesteps = 100 + 50 * step
        callback.update_locals({"dones": [False, True], "infos": [{}, {"is_success": success}]})
        callback.on_step()
    assert out.getvalue() == ""  # the interval has not passed
    start = callback._last_time
    assert callback.status(start + 10.0) == (
        "step 300/1000 (30%)  20 steps/s  episodes 11  success 0.67 (last 3)  stage 0 (one)  ETA 35s"
    )
    callback.report(start + 10.0)
    assert out.getvalue().startswith("[sb3_blocks.train] step 300/1000") and callback.lines == 1
    stage[0] = "1 (two)"  # the next learn call is in a new stage: the window restarts
    callback.on_training_start({}, {})
    assert "success - (no episode finished in this stage)  stage 1 (two)" in callback.status(callback._last_time + 1)
    assert "ETA -" in callback.status(callback._last_time + 1)  # no step since: no rate yet
    with pytest.raises(ValueError, match="progress interval must be >= 0"):
        ProgressCallback(10, interval=-1)


def test_heartbeat_prints_until_the_block_ends():
    out = io.StringIO()
    with Heartbeat(lambda: "still here", interval=0.02, file=out):
        time.sleep(0.2)
    count = out.getvalue().count("still here\n")
    assert count >= 2
    time.sleep(0.1)
    assert out.getvalue().count("still here\n") == count  # stopped with the block
    quiet = io.StringIO()
    with Heartbeat(lambda: "never", interval=0, file=quiet):
        time.sleep(0.05)
    assert quiet.getvalue() == ""
