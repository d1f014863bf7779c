"""A first run that speaks when piped: `LineProgress` lines during a fit, quiet notices, TensorBoard + CSV logs."""

from __future__ import annotations

import io
import subprocess
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from fourierpc.callbacks import RolloutCallback, StageTimes, format_stage_times
from fourierpc.callbacks.progress import LineProgress, format_duration
from tests.reliability._helpers import fit_command, fit_config, subprocess_env, write_cache

SILENCED = ("litlogger", "litmodels", "tensorboardX", "LeafSpec", "smaller than the logging interval")


def test_format_duration() -> None:
    assert [format_duration(s) for s in (0, 59.4, 61, 3599, 3600, 7500)] == [
        "0s",
        "59s",
        "1m01s",
        "59m59s",
        "1h00m",
        "2h05m",
    ]
    assert format_duration(float("inf")) == format_duration(-1) == "?"


def test_line_progress_validates_arguments() -> None:
    with pytest.raises(ValueError, match="every_n_steps"):
        LineProgress(every_n_steps=0)
    with pytest.raises(ValueError, match="every_s"):
        LineProgress(every_s=0)
    stream = io.StringIO()
    bar = LineProgress(stream=stream)
    bar.print("a")
    bar.disable()
    bar.print("b")
    assert stream.getvalue() == "a\n"


def test_format_stage_times() -> None:
    line = format_stage_times({"data": 216, "training": 912, "rollouts": 60, "total": 1188}, steps=2000, episodes=50)
    assert line == (
        "stage times: data 3m36s, training 15m12s (2,000 steps, 2.19 steps/s), rollouts 1m00s (50 episodes), "
        "total 19m48s"
    )
    assert (
        format_stage_times({"training": 0.0, "total": 1.0}, steps=5) == "stage times: training 0s (5 steps), total 1s"
    )


def test_stage_times_splits_the_fit_and_takes_evaluations_out_of_training(monkeypatch, capsys) -> None:  # noqa: ANN001
    clock = iter([100.0, 130.0, 140.0, 400.0, 520.0, 600.0])  # created, setup, train start, train end, teardown; quiet
    monkeypatch.setattr("fourierpc.callbacks.stage_times.time.monotonic", lambda: next(clock))
    rollouts = RolloutCallback(envs=None)
    stages = StageTimes()
    trainer = SimpleNamespace(callbacks=[rollouts, stages], global_step=0)
    stages.setup(trainer, None, "fit")
    stages.on_train_start(trainer, None)
    rollouts.elapsed_s, rollouts.episodes_run = 60.0, 20  # an evaluation inside the training loop
    trainer.global_step = 1000
    stages.on_train_end(trainer, None)
    rollouts.elapsed_s, rollouts.episodes_run = 150.0, 40  # and one at fit end
    stages.teardown(trainer, None, "fit")
    assert stages.stages == {"data": 30.0, "training": 200.0, "rollouts": 150.0, "total": 420.0}
    assert capsys.readouterr().out.strip() == (
        "stage times: data 30s, training 3m20s (1,000 steps, 5.00 steps/s), rollouts 2m30s (40 episodes), total 7m00s"
    )
    quiet = StageTimes(verbose=False)
    quiet.teardown(trainer, None, "fit")  # the training loop never started: nothing to say
    assert quiet.stages == {} and capsys.readouterr().out == ""


@pytest.mark.timeout(300)
def test_piped_fit_prints_progress_lines_while_training_and_writes_tensorboard(tmp_path: Path) -> None:
    write_cache(tmp_path / "cache")
    marker = tmp_path / "seen-step-100"
    wait = {
        "class_path": "reliability._helpers.WaitForFile",
        "init_args": {"step": 100, "path": str(marker), "max_seconds": 120.0},
    }
    config = fit_config(tmp_path, max_steps=150, every=1000, extra_callbacks=[wait])
    argv = fit_command(config, "--trainer.enable_progress_bar=true", "--trainer.log_every_n_steps=50")
    err_file = open(tmp_path / "stderr.txt", "w")  # noqa: SIM115 - a file, so a full stderr pipe cannot block the run
    proc = subprocess.Popen(argv, env=subprocess_env(), stdout=subprocess.PIPE, stderr=err_file, text=True, bufsize=1)
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 240
        for line in proc.stdout:  # the run blocks after step 100 until the marker exists
            lines.append(line.rstrip("\n"))
            if line.startswith("step 100/150"):
                marker.write_text("seen")
            assert time.monotonic() < deadline, "fit took too long"
        code = proc.wait(60)
        err = (tmp_path / "stderr.txt").read_text()
        assert code == 0, "fit failed:\n" + "\n".join(lines[-20:]) + "\n" + err[-4000:]
    finally:
        if proc.poll() is None:
            proc.kill()
        err_file.close()
    assert marker.exists(), "no 'step 100/150' line arrived while the run was training:\n" + "\n".join(lines)
    step_line = next(line for line in lines if line.startswith("step 100/150"))
    assert "train/loss" in step_line and "steps/s" in step_line and "ETA" in step_line, step_line
    assert any(line.startswith("training: 150 steps") for line in lines), lines
    assert any(line.startswith("training done: step 150") for line in lines), lines
    stage_line = next((line for line in lines if line.startswith("stage times: ")), None)
    assert stage_line is not None, "no stage times line at the end:\n" + "\n".join(lines[-10:])
    assert stage_line.startswith("stage times: data ") and "training " in stage_line, stage_line
    assert "(150 steps, " in stage_line and "total " in stage_line and "rollouts" not in stage_line, stage_line
    output = "\n".join(lines) + err
    for notice in SILENCED:
        assert notice not in output, f"{notice!r} was printed:\n{output[-4000:]}"
    logs = tmp_path / "run" / "lightning_logs"
    assert list(logs.glob("version_0/events.out.tfevents.*")), sorted(p.name for p in logs.rglob("*"))
    assert (logs / "version_0" / "metrics.csv").is_file()
    assert sorted(p.name for p in logs.iterdir()) == ["version_0"]  # both loggers in one folder


def test_progress_bar_writes_whole_lines_to_a_pipe() -> None:
    from fourierpc._bars import progress_bar

    stream = io.StringIO()  # no terminal
    bar = progress_bar(file=stream, total=3, desc="demos", unit="demo", mininterval=0)
    for _ in range(3):
        bar.update(1)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue() and len(lines) == len(set(lines)) >= 2, lines
    assert lines[0].startswith("demos:   0%") and "3/3" in lines[-1], lines


def test_cli_quiet_notices_reach_worker_processes(monkeypatch) -> None:  # noqa: ANN001
    """The CLI sets the variable its spawned workers read; a worker that inherits it drops ManiSkill's notices."""
    import logging
    import os
    import sys

    from fourierpc._notices import QUIET_ENV
    from fourierpc.cli.trainer_setup import quiet_notices

    monkeypatch.delenv(QUIET_ENV, raising=False)
    quiet_notices()
    assert os.environ[QUIET_ENV] == "1"
    log = logging.getLogger("mani_skill ")

    def record(msg: str) -> logging.LogRecord:
        return log.makeRecord(log.name, logging.WARNING, __file__, 0, msg, None, None)

    assert not log.filter(record("mani_skill is not installed with git."))
    assert log.filter(record("No initial pose set for actor builder of my_marker, setting to default pose"))
    quiet_notices()  # idempotent: one filter per logger however often the CLI is built
    assert len(log.filters) == 1
    rank_zero = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    assert len(rank_zero.filters) == 1
    tip = rank_zero.makeRecord(rank_zero.name, logging.INFO, __file__, 0, "pip install litlogger for ...", None, None)
    assert not rank_zero.filter(tip) and rank_zero.filter(record("GPU available: False"))
    # a fresh process (as a spawn worker is) keeps the notices unless it inherits the variable
    code = (
        "import logging; from fourierpc._notices import inherit_quiet_notices; inherit_quiet_notices(); "
        "log = logging.getLogger('mani_skill '); "
        "r = log.makeRecord(log.name, 30, 'x', 0, 'No initial pose set for actor builder of goal_region', None, None); "
        "print(bool(log.filter(r)))"
    )
    for env, kept in ((dict(os.environ), "False"), ({k: v for k, v in os.environ.items() if k != QUIET_ENV}, "True")):
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        assert out.stdout.strip() == kept
