"""``rog-cell demo`` and the trials behind it (``rog_cell.trials``), on the simulated cell."""

from __future__ import annotations

import json

import pytest

from rog_cell.cell import pick as pick_module
from rog_cell.cell.config import load_config
from rog_cell.cell.devices import DeviceFault
from rog_cell.cli import main
from rog_cell.trials import run_trials, with_overrides

KEYS = {"trials", "successes", "success_rate", "cycle_s_mean", "cycle_s_median", "plan_ms_median", "failures"}


def test_demo_prints_the_table_and_a_json_last_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--trials", "2", "--seed", "3", "--masks", "truth", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0].split()[:3] == ["produce", "scene", "estimator"]
    data = json.loads(out[-1])
    assert KEYS <= data.keys()
    assert data["trials"] == 2 and data["produce"] == "tomato" and data["scene"] == "single"
    assert 0 <= data["successes"] <= 2 and data["success_rate"] == data["successes"] / 2
    assert data["successes"] + sum(data["failures"].values()) == 2
    if data["successes"]:
        assert 0.5 < data["cycle_s_mean"] < 30.0 and data["plan_ms_median"] > 0.0
        assert data["target_ms_median"] > 0.0  # building the planner's input, timed apart


def test_demo_refuses_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--trials", "0"]) == 2
    assert "--trials" in capsys.readouterr().err
    assert main(["demo", "--time-scale", "-1"]) == 2
    assert "--time-scale" in capsys.readouterr().err


def test_a_job_that_ends_before_any_pick_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    """A fault on the way to the observation pose leaves no pick record: the failure names it."""

    async def faulting_move(self: object, q_goal: object) -> None:
        raise DeviceFault("controller stopped answering", code=7, device="robot")

    monkeypatch.setattr(pick_module.PickRunner, "move_to_joints", faulting_move)
    config = with_overrides(load_config(None), time_scale=20.0, estimator=None, calibrated=True)
    summary = run_trials(config, produce="tomato", scene="single", trials=1, seed=3)
    assert summary.successes == 0
    (key,) = summary.failures
    assert key.startswith("no_record:") and "controller stopped answering" in key
