"""``serve --headless-steps N --fail-on ...``: the CI gate names each broken criterion."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from app.headless import Criterion, parse_fail_on, verdict
from robot.errors import InvalidParameter

ROOT = Path(__file__).resolve().parents[1]
PASSING: dict[str, Any] = {
    "collisions": 0,
    "self_collisions": 0,
    "max_tracking_error_mm": 4.9,
    "joint_limit_steps": 0,
    "max_joint_speed_ratio": 0.99,
    "torque_over_steps": 0,
}


def serve(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", "serve", *args], capture_output=True, text=True, timeout=120, cwd=ROOT
    )


def test_parse_the_three_criteria() -> None:
    assert parse_fail_on("collision, tracking-mm=5,limits") == (
        Criterion("collision"),
        Criterion("tracking-mm", 5.0),
        Criterion("limits"),
    )
    assert parse_fail_on(None) == () and parse_fail_on("") == ()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("collisions", "unknown criterion 'collisions'; known: collision, tracking-mm=<mm>, limits"),
        ("limits=3", "unknown criterion 'limits=3'"),
        ("tracking-mm", "tracking-mm needs a positive number of mm"),
        ("tracking-mm=-1", "tracking-mm needs a positive number of mm"),
        ("tracking-mm=nan", "tracking-mm needs a positive number of mm"),
    ],
)
def test_bad_criteria_are_refused_by_name(text: str, message: str) -> None:
    with pytest.raises(InvalidParameter, match=message.replace("(", r"\(")):
        parse_fail_on(text)


@pytest.mark.parametrize(
    ("change", "broken"),
    [
        ({}, None),
        ({"collisions": 2}, "collision (2 with obstacles, 0 self-collisions)"),
        ({"self_collisions": 1}, "collision (0 with obstacles, 1 self-collisions)"),
        ({"max_tracking_error_mm": 5.0}, None),  # at the threshold: kept
        ({"max_tracking_error_mm": 5.01}, "tracking-mm=5 (largest tracking error 5.01 mm)"),
        ({"max_tracking_error_mm": float("nan")}, "tracking-mm=5 (largest tracking error nan mm)"),
        ({"joint_limit_steps": 3}, "limits (3 steps at a position limit"),
        ({"max_joint_speed_ratio": 1.02}, "peak speed 1.02 of the limit"),
        ({"torque_over_steps": 7}, "7 steps over an effort limit"),
    ],
)
def test_each_criterion_breaks_exactly_past_its_bound(change: dict[str, Any], broken: str | None) -> None:
    out = verdict(PASSING | change, parse_fail_on("collision,tracking-mm=5,limits"))
    if broken is None:
        assert out == []
    else:
        assert len(out) == 1 and broken in out[0]


def test_cli_fails_naming_the_criterion_and_still_prints_the_summary() -> None:
    ok = serve("--headless-steps", "300", "--fail-on", "collision,tracking-mm=50,limits")
    assert ok.returncode == 0, ok.stderr
    summary = json.loads(ok.stdout.strip().splitlines()[-1])
    assert summary["failed"] == [] and summary["max_tracking_error_mm"] <= 50
    assert 0 < summary["first_step_s"] < 60
    bad = serve("--headless-steps", "300", "--fail-on", "tracking-mm=0.0001")
    assert bad.returncode == 1
    summary = json.loads(bad.stdout.strip().splitlines()[-1])
    assert summary["max_tracking_error_mm"] > 0.0001
    assert "failed: tracking-mm=0.0001 (largest tracking error" in bad.stderr
    assert summary["failed"] and summary["failed"][0].startswith("tracking-mm=0.0001")


def test_cli_refuses_an_unknown_criterion_and_fail_on_without_a_run() -> None:
    unknown = serve("--headless-steps", "10", "--fail-on", "collision,speed")
    assert unknown.returncode == 2 and "unknown criterion 'speed'" in unknown.stderr
    alone = serve("--fail-on", "collision", "--port", "0")
    assert alone.returncode == 2 and "--fail-on needs --headless-steps" in alone.stderr
