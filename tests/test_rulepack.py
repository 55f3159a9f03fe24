"""Rule-pack validation: every malformed pack fails fast with file and line."""

from __future__ import annotations

import pytest

from dio_bench import Oracle, RulePackError
from dio_bench.oracle import rulepack

GOOD = "dio_label(crash, -1).\n0.3::a.\ncrash :- a.\n"


def error_of(text: str, tmp_path, name: str = "pack.pl") -> str:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(RulePackError) as err:
        Oracle.from_file(path)
    return str(err.value)


def test_good_pack_loads():
    oracle = Oracle.from_string(GOOD)
    assert oracle.labels == {"crash": -1.0}
    assert oracle.query([]) == pytest.approx({"crash": 0.3})


def test_syntax_error_names_file_and_line(tmp_path):
    msg = error_of("dio_label(crash, -1).\ncrash :- a\nb.\n", tmp_path)
    assert msg.startswith(f"{tmp_path / 'pack.pl'}:3:")


def test_no_label(tmp_path):
    assert "no label declared" in error_of("0.3::a.\nb :- a.\n", tmp_path)


def test_label_without_rule_names_its_line(tmp_path):
    msg = error_of("0.3::a.\ndio_label(crash, -1).\ndio_label(oops, 1).\ncrash :- a.\n", tmp_path)
    assert "pack.pl:3:" in msg and "oops" in msg and "no rule defines it" in msg


def test_indicator_not_a_number(tmp_path):
    msg = error_of("dio_label(crash, bad).\ncrash :- true.\n", tmp_path)
    assert "pack.pl:1:" in msg and "not a number" in msg


@pytest.mark.parametrize("text, line", [
    ("dio_label(crash, -1).\n1.5::a.\ncrash :- a.\n", 2),
    ("dio_label(crash, -1).\ncrash :- a.\n-0.1::a.\n", 3),
    ("dio_label(crash, -1).\n0.6::a; 0.6::b.\ncrash :- a.\n", 2),
    ("dio_label(crash, -1).\n2::crash :- b.\nb.\n", 2),
])
def test_probability_outside_unit_interval(tmp_path, text, line):
    msg = error_of(text, tmp_path)
    assert f"pack.pl:{line}:" in msg and ("outside [0, 1]" in msg or "sum to" in msg)


def test_missing_file_is_a_rule_pack_error(tmp_path):
    with pytest.raises(RulePackError, match="cannot read rule pack"):
        Oracle.from_file(tmp_path / "nope.pl")


def test_bad_dio_key(tmp_path):
    assert "dio_key expects Name/Arity" in error_of(
        "dio_label(c, -1).\nc :- a.\ndio_key(a).\n", tmp_path)


def test_input_predicates_may_be_empty():
    # without the generated guard, ProbLog raises UnknownClause for obstacle/2 with no facts
    pack = "dio_label(crash,-1).\ndio_input(obstacle(X,0)) :- between(1,2,X).\ncrash :- obstacle(1,0).\n"
    for engine in ("reference", "compiled"):
        oracle = Oracle.from_string(pack, engine=engine)
        assert oracle.query([]) == {"crash": 0.0}
        assert oracle.query(["obstacle(1,0)."]) == {"crash": 1.0}


def test_non_terminating_grounding_is_stopped(monkeypatch):
    monkeypatch.setattr(rulepack, "GROUNDING_LIMIT_S", 1.0)
    pack = ("dio_label(inf, -1).\nnat(0).\nnat(s(X)) :- nat(X).\n"
            "inf :- nat(X), X == stop.\n")
    for engine in ("reference", "compiled"):
        oracle = Oracle.from_string(pack, engine=engine)
        with pytest.raises(RulePackError, match="grounding"):
            oracle.query([])


def test_content_hash_identifies_the_pack():
    a = rulepack.RulePack.from_string(GOOD)
    b = rulepack.RulePack.from_string(GOOD + "% a comment\n")
    assert a.sha256 != b.sha256 and a.sha256 == rulepack.RulePack.from_string(GOOD).sha256
