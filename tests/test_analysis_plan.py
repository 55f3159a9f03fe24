"""The analysis plan as data: versions folded in order, what a finding's label depends on,
and a malformed plan refused in one line."""

from __future__ import annotations

import pytest

from dio_bench.errors import DioError
from dio_bench.experiments.analysis import RULES, parse, plan

FIRST = """
versions:
  - version: 1
    fixed: "2026-01-01T00:00:00+00:00"
    why: first
    set:
      leaderboard: {metrics: [m], baselines: [none], test: signed-rank, correction: holm,
                    families: [], level: 0.05, estimand: mean, headline: {beta: 1},
                    power: 0.8}
      paper: {extreme: runner-up, correction: holm, level: 0.05, estimand: mean,
              learns: 0.5}
"""
SECOND = FIRST + """
  - version: 2
    fixed: "2026-02-01T00:00:00+00:00"
    why: families changed after looking
    set:
      leaderboard: {families: [baseline, metric]}
"""


def test_versions_fold_in_order_and_name_what_changed_each_rule():
    p = parse(SECOND)
    assert p.rules("leaderboard")["families"] == ["baseline", "metric"]
    assert p.rules("leaderboard", version=1)["families"] == []
    assert p.rules("leaderboard")["level"] == 0.05  # kept from version 1
    assert p.changed("leaderboard").version == 2
    assert p.changed("leaderboard", ["level"]).version == 1
    assert p.changed("paper").version == 1


def test_a_finding_is_confirmatory_only_when_every_row_started_after_its_rules():
    p = parse(SECOND)
    after, before = "2026-03-01T00:00:00+00:00", "2026-01-15T00:00:00+00:00"
    assert p.label("leaderboard", [after, after]) == "confirmatory"
    assert p.label("leaderboard", [after, before]) == "exploratory"
    assert p.label("leaderboard", []) == "exploratory"          # no rows, nothing confirmed
    assert p.label("leaderboard", ["not a time"]) == "exploratory"
    # the paper's rules did not change in version 2: the same rows confirm its claims
    assert p.label("paper", [before]) == "confirmatory"


@pytest.mark.parametrize(("text", "says"), [
    ("versions: []", "non-empty 'versions' list"),
    (FIRST.replace("version: 1", "version: 2"), "version 2 follows 0"),
    (FIRST.replace('"2026-01-01T00:00:00+00:00"', '"2026-01-01"'), "ISO time with its zone"),
    (FIRST.replace("power: 0.8", "power: 0.8, seeds: 9"), "unknown rules ['seeds']"),
    (FIRST.replace("power: 0.8", ""), "missing ['power']"),
    (FIRST.replace("estimand: mean,", "estimand: median,"), "estimand must be one of"),
    (SECOND.replace('"2026-02-01T00:00:00+00:00"', '"2025-12-01T00:00:00+00:00"'),
     "fixed after the one before"),
    # a study added later sets every rule of it where it first appears
    (SECOND.replace("leaderboard: {families: [baseline, metric]}",
                    "knowledge: {metrics: [m], baseline: none}"),
     "version 2 must set every rule of knowledge"),
])
def test_a_malformed_plan_is_refused_in_one_line(text, says):
    with pytest.raises(DioError, match=None) as err:
        parse(text)
    assert says in str(err.value) and "\n" not in str(err.value)


def test_a_study_added_later_has_no_rules_before_its_version():
    assert parse(SECOND).rules("knowledge") == {}
    p = plan()
    first = next(v for v in p.versions if "knowledge" in v.sets)
    assert first.version > 1 and p.rules("knowledge", version=first.version - 1) == {}
    assert p.changed("knowledge", ["metrics", "baseline"]).version == first.version


def test_a_finding_is_labelled_by_the_rules_that_decide_it():
    """Version 5 changed only how the graceful verdict is read: the degraded arms' tests
    against `none` keep version 4's date, the verdict takes version 5's."""
    p = plan()
    v4, v5 = p.versions[3], p.versions[4]
    between = (v4.fixed + (v5.fixed - v4.fixed) / 2).isoformat()
    assert p.label("knowledge", [between], ["metrics", "test", "level"]) == "confirmatory"
    assert p.label("knowledge", [between], ["metrics", "graceful"]) == "exploratory"
    assert p.label("knowledge", [between]) == "exploratory"
    assert p.rules("knowledge")["graceful"]["most"] == "every-alternative"


def plan_text_with_graceful(value: str) -> str:
    """SECOND with a third version that founds the knowledge study, its graceful rule
    ``value``."""
    return SECOND + f"""
  - version: 3
    fixed: "2026-03-01T00:00:00+00:00"
    why: the study
    set:
      knowledge: {{metrics: [m], baseline: none, test: signed-rank, correction: holm,
                  families: [method], level: 0.05, estimand: mean, quality: {{}},
                  break_even: {{}}, graceful: {value}}}
"""


def test_the_graceful_rule_is_a_name_or_a_mapping_that_says_its_measure():
    assert parse(plan_text_with_graceful("loss")).rules("knowledge")["graceful"] == "loss"
    full = "{measure: loss, most: every-alternative, carry: most-cells}"
    assert parse(plan_text_with_graceful(full)).rules("knowledge")["graceful"]["carry"] == \
        "most-cells"


@pytest.mark.parametrize("value, says", [
    ("{measure: loss, most: runner-up}", "graceful most 'runner-up' is not one of"),
    ("{most: every-alternative}", "graceful needs its measure"),
    ("[loss]", "graceful is a name or a mapping"),
])
def test_a_malformed_graceful_rule_is_refused_in_one_line(value, says):
    text = plan_text_with_graceful(value)
    with pytest.raises(DioError) as err:
        parse(text)
    assert says in str(err.value) and "\n" not in str(err.value)


def test_the_committed_plan_sets_every_rule_and_cites_its_current_version():
    p = plan()
    for experiment, names in RULES.items():
        assert set(p.rules(experiment)) == names
    assert p.cite().startswith(f"v{p.current.version}, fixed ")
    # version 2 is the change of families the plan page discloses
    assert p.versions[1].commit == "c04b3e7" and "families" in p.versions[1].sets["leaderboard"]
