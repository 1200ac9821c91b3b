"""SelectionPolicy: one set of defaults for every entry point, the CLI's flags, and the reports' record of it."""

import dataclasses
import inspect
import json

import pytest

from s4g_drake.clearing.diagram import build_clearing_diagram, clearing_selector
from s4g_drake.clearing.trials import TrialOptions, build_report
from s4g_drake.cli import build_parser, selection_policy
from s4g_drake.grasping.detector import S4GDetector
from s4g_drake.grasping.selection import PolicyError, SelectionPolicy, settings
from s4g_drake.reports.evaluation import tally
from s4g_drake.systems.selector import GraspSelector
from s4g_drake.world.config import WorkcellConfig

COMMANDS = {"clear": ["clear", "--report", "t.json"], "demo": ["demo"],
            "evaluate": ["evaluate", "--scenes", "1", "--seed", "5000", "--report", "e.json"]}


def test_the_defaults_are_the_clearing_commands():
    assert SelectionPolicy() == SelectionPolicy(workcell_filter=True, occlusion_filter=False, cone_filter=True, align=True,
                                                seen_preference=True, repair=True, push_allowance=0.0)


def test_every_entry_point_defaults_to_the_one_policy():
    defaults = [S4GDetector.__dataclass_fields__["policy"].default, TrialOptions().policy,
                *(inspect.signature(f).parameters["policy"].default
                  for f in (tally, clearing_selector, build_clearing_diagram, GraspSelector.__init__))]
    assert defaults == [SelectionPolicy()] * len(defaults)
    parser = build_parser()
    assert {name: selection_policy(parser.parse_args(argv)) for name, argv in COMMANDS.items()} == dict.fromkeys(COMMANDS, SelectionPolicy())


def test_detect_keeps_its_opt_in_alignment_and_repair():
    assert selection_policy(build_parser().parse_args(["detect", "c.npy", "--out", "g.json"])) == SelectionPolicy(align=False, repair=False)


@pytest.mark.parametrize("flags, changed", [
    (["--no-cone-filter"], {"cone_filter": False, "align": False}), (["--no-align"], {"align": False}),
    (["--no-workcell-filter"], {"workcell_filter": False}), (["--occlusion-filter"], {"occlusion_filter": True}),
    (["--no-seen-preference"], {"seen_preference": False}), (["--no-repair"], {"repair": False}),
    (["--push-allowance", "0.005"], {"push_allowance": 0.005})])
def test_the_clear_flags_set_their_options_alone(flags, changed):
    assert selection_policy(build_parser().parse_args(COMMANDS["clear"] + flags)) == SelectionPolicy(**changed)


@pytest.mark.parametrize("options, message", [({"cone_filter": False, "align": True}, "needs the cone filter"),
                                              ({"push_allowance": 0.011}, "push-allowance must be between 0 and 0.01 m")])
def test_contradicting_or_out_of_range_options_are_refused(options, message):
    with pytest.raises(PolicyError, match=message):
        SelectionPolicy(**options)


def test_a_trial_report_records_the_policy_it_can_be_rebuilt_from():
    policy = SelectionPolicy(occlusion_filter=True, repair=True, push_allowance=0.004)
    report = json.loads(json.dumps(build_report(TrialOptions(policy=policy), [], object(), "test", WorkcellConfig(), [])))
    assert SelectionPolicy(**{f.name: report[f.name] for f in dataclasses.fields(SelectionPolicy)}) == policy
    assert report["selection"] == settings(policy)
