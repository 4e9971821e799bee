"""Settings that train against a clock (``[settings.clock]``): their definition, sweep.json,
and a real local sweep whose runs are live runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rtrl.experiments.backends import run_local
from rtrl.experiments.sweep import (
    Setting,
    Sweep,
    SweepError,
    check_or_write_sweep_json,
    load_sweep,
)
from rtrl.realtime.live_config import LIVE_FILE

CLOCK = {"clock": "virtual", "dt": 0.05, "compute_ms": 145, "inference_workers": "auto"}
TINY = {"hidden_sizes": [16, 16], "batch_size": 8}


def clocked(steps: int = 120) -> Sweep:
    return Sweep(
        "clocked",
        "one worker against staggered ones",
        (
            Setting("one-worker", "rtac", overrides=TINY, clock={**CLOCK, "inference_workers": 1}),
            Setting("staggered", "rtac", overrides=TINY, clock=CLOCK),
        ),
        ("Pendulum-v1",),
        (0,),
        steps,
        {"start_training": 40, "eval_every": 100, "eval_episodes": 1, "checkpoint_every": 100},
    )


def test_a_setting_s_clock_is_checked_and_kept_with_its_defaults_filled_in():
    setting = Setting("staggered", "rtac", clock=CLOCK)
    assert setting.clock["inference_workers"] == "auto"
    assert setting.clock["world"] == "stepped"  # LiveConfig.to_dict() fills it in
    assert setting.to_dict()["clock"] == setting.clock
    assert "clock" not in Setting("rtac", "rtac").to_dict()  # as written before clocks
    again = Setting.from_dict(json.loads(json.dumps(setting.to_dict())))
    assert again == setting


@pytest.mark.parametrize(
    ("clock", "real_time", "named"),
    [
        ({"clock": "virtual"}, True, "dt"),
        ({**CLOCK, "dt": -1}, True, "--dt must be"),
        ({**CLOCK, "inference_workers": 0}, True, "--inference-workers"),
        ({**CLOCK, "spin": 1}, True, "spin"),
        (CLOCK, False, "real_time must be true"),
        ("fast", True, "clock is a table"),
    ],
)
def test_a_bad_clock_names_its_setting(clock, real_time, named):
    with pytest.raises(SweepError, match=f"setting 'x'.*{named}"):
        Setting("x", "sac", real_time=real_time, clock=clock)


def test_a_toml_clock_table_loads(tmp_path: Path):
    path = tmp_path / "clocked.toml"
    path.write_text(
        'name = "c"\ndescription = "d"\nenvs = ["Pendulum-v1"]\nseeds = [0]\nsteps = 100\n'
        '[[settings]]\nlabel = "staggered"\nagent = "rtac"\n'
        '[settings.clock]\nclock = "virtual"\ndt = 0.05\ncompute_ms = 145\n'
        'inference_workers = "auto"\n'
    )
    sweep = load_sweep(path)
    assert sweep.settings[0].clock["compute_ms"] == 145
    assert sweep.runs(tmp_path / "out")[0].clock == sweep.settings[0].clock


def test_a_changed_clock_is_refused_on_the_folder(tmp_path: Path):
    check_or_write_sweep_json(clocked(), tmp_path)
    other = clocked()
    changed = Setting("staggered", "rtac", overrides=TINY, clock={**CLOCK, "compute_ms": 100})
    other = Sweep(other.name, other.description, (other.settings[0], changed), other.envs,
                  other.seeds, other.steps, other.train)  # fmt: skip
    with pytest.raises(SweepError, match=r"setting 'staggered' differs .*clock"):
        check_or_write_sweep_json(other, tmp_path)


def test_a_local_sweep_trains_each_clocked_run_against_its_clock(tmp_path: Path):
    sweep = clocked()
    check_or_write_sweep_json(sweep, tmp_path)
    outcomes = run_local(sweep.runs(tmp_path), workers=2, threads=1)
    assert [(o.status, o.step) for o in outcomes] == [("finished", 120)] * 2
    for run in sweep.runs(tmp_path):
        stored = json.loads((run.folder / LIVE_FILE).read_text())
        assert stored["inference_workers"] == run.clock["inference_workers"]
        summary = json.loads((run.folder / "realtime" / "0" / "summary.json").read_text())
        assert summary["action_age_steps"]["max"] in (3, 4)  # decisions of 2.9 steps
    again = run_local(sweep.runs(tmp_path), workers=2, threads=1)
    assert {o.status for o in again} == {"already finished"}
