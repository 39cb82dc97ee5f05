"""The driver options of planrl evaluate, render and collect: declared once, one name each, one meaning."""

from __future__ import annotations

import pytest

from services import collect, evaluate, render
from services.drivers import DriverError, driver_env

PARSERS = {"evaluate": evaluate._parser, "render": render._parser, "collect": collect._parser}


@pytest.mark.parametrize("command", sorted(PARSERS))
def test_every_command_reads_the_driver_options_alike(command):
    args = PARSERS[command]().parse_args(["--action-mode", "control", "--rule-brake", "--no-feasibility", "--sample"])
    assert driver_env(args, None) == {"action_mode": "control", "rule_brake": True, "feasibility_check": False}
    assert args.sample
    assert driver_env(PARSERS[command]().parse_args([]), None) == {"action_mode": "plan"}


@pytest.mark.parametrize("command", ["render", "collect"])
def test_the_old_mode_option_still_works_where_it_was_and_says_it_is_deprecated(command, capsys):
    assert driver_env(PARSERS[command]().parse_args(["--mode", "control"]), None) == {"action_mode": "control"}
    assert "--mode is deprecated here: use --action-mode" in capsys.readouterr().err


def test_evaluate_has_no_mode_option():
    with pytest.raises(SystemExit):
        evaluate._parser().parse_args(["--mode", "control"])


def test_a_checkpoint_keeps_its_action_mode():
    args = render._parser().parse_args(["--rule-brake"])
    assert driver_env(args, {"action_mode": "control"}) == {"action_mode": "control", "rule_brake": True}
    assert driver_env(args, {}) == {"action_mode": "plan", "rule_brake": True}
    other = collect._parser().parse_args(["--action-mode", "control"])
    with pytest.raises(DriverError, match="x.pt was trained in plan mode; --action-mode control does not fit"):
        driver_env(other, {"action_mode": "plan"}, "x.pt")
