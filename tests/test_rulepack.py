"""Rule-pack validation: every malformed pack fails fast with file and line."""

from __future__ import annotations

import hashlib
import os
import threading

import pytest

from dio_bench import DioError, Oracle, RulePackError
from dio_bench.oracle import rulepack
from dio_bench.oracle.rulepack import RulePack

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


NON_TERMINATING = ("dio_label(inf, -1).\nnat(0).\nnat(s(X)) :- nat(X).\n"
                   "inf :- nat(X), X == stop.\n")


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("engine", ["reference", "compiled"])
def test_non_terminating_grounding_is_stopped(engine):
    oracle = Oracle.from_string(NON_TERMINATING, engine=engine, compile_limit_s=1.0)
    with pytest.raises(RulePackError, match="grounding did not finish within 1 s"):
        oracle.query([])


@pytest.mark.parametrize("engine", ["reference", "compiled"])
def test_the_limit_holds_outside_the_main_thread(engine):
    """No alarm signal: the bound is the same in any thread (there was none before)."""
    oracle = Oracle.from_string(NON_TERMINATING, engine=engine, compile_limit_s=1.0)
    errors = []

    def query():
        try:
            oracle.query([])
        except RulePackError as err:
            errors.append(str(err))

    thread = threading.Thread(target=query)
    thread.start()
    thread.join(timeout=60)
    assert not thread.is_alive()
    assert len(errors) == 1 and "grounding did not finish within 1 s" in errors[0]


def test_limits_come_from_the_environment(monkeypatch):
    monkeypatch.setenv("DIO_BENCH_COMPILE_LIMIT_S", "2.5")
    monkeypatch.setenv("DIO_BENCH_COMPILE_MEMORY_MB", "700")
    oracle = Oracle.from_string(GOOD)
    assert (oracle.limits.seconds, oracle.limits.memory_mb) == (2.5, 700)
    assert oracle.engine.limits == oracle.limits
    # an explicit value wins over the environment
    assert Oracle.from_string(GOOD, compile_limit_s=9).limits.seconds == 9
    monkeypatch.setenv("DIO_BENCH_COMPILE_LIMIT_S", "soon")
    with pytest.raises(DioError, match="DIO_BENCH_COMPILE_LIMIT_S must be a number"):
        Oracle.from_string(GOOD)


def test_content_hash_identifies_the_pack():
    a = rulepack.RulePack.from_string(GOOD)
    b = rulepack.RulePack.from_string(GOOD + "% a comment\n")
    assert a.sha256 != b.sha256 and a.sha256 == rulepack.RulePack.from_string(GOOD).sha256


def test_content_hash_of_a_pack_without_includes_is_the_hash_of_its_text(tmp_path):
    path = tmp_path / "pack.pl"
    path.write_text(GOOD)
    assert RulePack.from_file(path).sha256 == hashlib.sha256(GOOD.encode()).hexdigest()


# ------------------------------------------------------------------ packs are data
EVIL = """open({marker!r}, "w").write("the pack ran Python")\n"""


@pytest.fixture
def evil(tmp_path):
    """A Python file that leaves a marker file when it is imported."""
    marker = tmp_path / "MARKER"
    (tmp_path / "evil.py").write_text(EVIL.format(marker=str(marker)))
    return tmp_path / "evil.py", marker


def test_use_module_of_a_python_file_is_refused_and_never_runs(tmp_path, evil):
    script, marker = evil
    pack = tmp_path / "pack.pl"
    pack.write_text(f":- use_module('{script}').\n" + GOOD)
    with pytest.raises(RulePackError) as err:
        Oracle.from_file(pack)
    msg = str(err.value)
    assert msg.startswith(f"{pack}:1: use_module/1 loads code") and "trusted=True" in msg
    assert "\n" not in msg
    for engine in ("compiled", "reference"):  # nor by any engine that never got the pack
        with pytest.raises(RulePackError):
            Oracle.from_file(pack, engine=engine)
    assert not marker.exists()


def test_a_trusted_pack_may_load_python(tmp_path, evil):
    script, marker = evil
    pack = tmp_path / "pack.pl"
    pack.write_text(f":- use_module('{script}').\n" + GOOD)
    oracle = Oracle.from_file(pack, trusted=True)
    assert oracle.pack.trusted and not Oracle.from_string(GOOD).pack.trusted
    assert oracle.query([]) == pytest.approx({"crash": 0.3})
    assert marker.exists()


@pytest.mark.parametrize("line, refused", [
    (":- consult('other.pl').", "consult/1 loads code"),
    (":- ensure_loaded('other.pl').", "ensure_loaded/1 loads code"),
    (":- load_external('x.py').", "load_external/1 loads code"),
    (":- ['other.pl'].", "[File] (consult) loads code"),
    (":- use_module(library(db)).", "use_module/1 loads code"),
    (":- use_module(library('../../evil.py')).", "use_module/1 loads code"),
    (":- use_module('lists.py', [memberchk/2]).", "use_module/2 loads code"),
    ("b :- call_external(f(1), R), R > 0.", "call_external/2 loads code"),
    ("b :- write(hello).", "write/1 does I/O"),
    ("b :- \\+ (a, writeln(x)).", "writeln/1 does I/O"),
    ("b :- findall(X, (a, debugprint(X)), _).", "debugprint/1 does I/O"),
    ("b :- maplist(write, [1, 2]).", "write/1 does I/O"),
    ("b :- call(nl).", "nl/0 does I/O"),
    ("b :- cmd_args(A), A = [].", "cmd_args/1 does I/O"),
    ("b :- subquery(a, P), P > 0.5.", "subquery/2 starts a nested inference"),
    ("b :- open('/etc/passwd', read, S), read(S, _).", "open/3 does I/O"),
    ("b :- see(f), seen.", "see/1 does I/O"),
    ("b :- G = consult(f), call(G).", "consult/1 loads code"),
    ("b :- call(use_module, 'x.py').", "use_module/1 loads code"),
])
def test_code_loading_and_io_are_refused_with_file_and_line(tmp_path, line, refused):
    msg = error_of(GOOD + line + "\n", tmp_path)
    assert msg.startswith(f"{tmp_path / 'pack.pl'}:4: {refused}"), msg


def test_goals_built_at_run_time_cannot_reach_refused_builtins(tmp_path, evil):
    """What no static check can see (the name is assembled while grounding) is refused by the
    engine: the refused built-ins are replaced in the engine that runs an untrusted pack."""
    script, marker = evil
    for body in (f"F = use_module, G =.. [F, '{script}'], call(G)",
                 f"X = use_module, call(X, '{script}')",
                 f"G = '.'('{script}', []), call(G)",
                 "F = write, call(F, hello)",
                 "concat([wri, te], W), G =.. [W, x], call(G)"):
        text = ":- use_module(library(string)).\n" + GOOD + f"b :- {body}.\ncrash :- b.\n"
        for engine in ("compiled", "reference"):
            oracle = Oracle.from_string(text, engine=engine)  # nothing to see statically
            with pytest.raises(RulePackError, match="rule packs are data"):
                oracle.query([])
    assert not marker.exists()


def test_pure_libraries_and_own_predicates_stay_allowed():
    pack = (":- use_module(library(lists)).\n:- use_module(library(apply)).\n"
            "dio_label(crash, -1).\nclose(a).\n0.5::p(1). 0.5::p(2).\n"
            "ok(X) :- p(X).\ncrash :- close(a), member(X, [1, 2]), call(ok, X).\n"
            "crash :- maplist(ok, [1]).\n")
    for engine in ("compiled", "reference"):
        assert Oracle.from_string(pack, engine=engine).query([]) == pytest.approx({"crash": 0.75})


# ------------------------------------------------------------------ dio_include
BASE = "% the shared part\ndio_label(crash, -1).\n0.3::a.\ncrash :- a.\n"


def write(path, text):
    path.write_text(text)
    return path


def test_include_expands_and_the_hash_covers_the_included_file(tmp_path):
    write(tmp_path / "base.pl", BASE)
    top = write(tmp_path / "top.pl", "% top\n:- dio_include('base.pl').\n"
                                      "dio_label(fine, 1).\nfine :- \\+ crash.\n")
    pack = RulePack.from_file(top)
    assert list(pack.labels) == ["crash", "fine"] and pack.includes == (str(tmp_path / "base.pl"),)
    assert BASE.strip() in pack.text and "dio_include" not in pack.text
    assert Oracle(pack).query([]) == pytest.approx({"crash": 0.3, "fine": 0.7})
    before = pack.sha256
    write(tmp_path / "base.pl", BASE.replace("0.3", "0.4"))
    after = RulePack.from_file(top)
    assert after.sha256 != before and after.sha256 == hashlib.sha256(after.text.encode()).hexdigest()
    assert Oracle(after).query([]) == pytest.approx({"crash": 0.4, "fine": 0.6})


def test_errors_in_an_included_file_name_that_file_and_line(tmp_path):
    write(tmp_path / "base.pl", "dio_label(crash, -1).\n\n1.5::a.\ncrash :- a.\n")
    top = write(tmp_path / "top.pl", "% top\n:- dio_include('base.pl').\nb.\n")
    with pytest.raises(RulePackError) as err:
        RulePack.from_file(top)
    assert str(err.value).startswith(f"{tmp_path / 'base.pl'}:3: probability 1.5")
    write(tmp_path / "base.pl", "dio_label(crash, -1).\ncrash :- a\nb.\n")  # syntax
    with pytest.raises(RulePackError, match=rf"^{tmp_path / 'base.pl'}:3:"):
        RulePack.from_file(top)
    # an error in the including file after the include still names its own line
    write(tmp_path / "base.pl", BASE)
    write(top, "% top\n:- dio_include('base.pl').\nb.\n:- consult(x).\n")
    with pytest.raises(RulePackError, match=rf"^{top}:4: consult/1"):
        RulePack.from_file(top)


def test_nested_includes(tmp_path):
    write(tmp_path / "a.pl", "0.3::a.\n")
    write(tmp_path / "b.pl", ":- dio_include(a).\ncrash :- a.\n")
    top = write(tmp_path / "top.pl", "dio_label(crash, -1).\n:- dio_include('b.pl').\n")
    pack = RulePack.from_file(top)
    assert [os.path.basename(p) for p in pack.includes] == ["b.pl", "a.pl"]
    assert Oracle(pack).query([]) == pytest.approx({"crash": 0.3})


@pytest.mark.parametrize("target, message", [
    ("../outside.pl", "not a path"),
    ("/etc/passwd", "not a path"),
    ("sub/base.pl", "not a path"),
    ("..", "not a path"),
    ("missing.pl", "does not exist"),
    ("link.pl", "outside the pack's directory"),
])
def test_includes_stay_in_the_pack_directory(tmp_path, target, message):
    pack_dir = tmp_path / "pack"
    (pack_dir / "sub").mkdir(parents=True)
    write(tmp_path / "outside.pl", BASE)
    write(pack_dir / "sub" / "base.pl", BASE)
    (pack_dir / "link.pl").symlink_to(tmp_path / "outside.pl")
    top = write(pack_dir / "top.pl", f"% top\n:- dio_include('{target}').\n")
    with pytest.raises(RulePackError) as err:
        RulePack.from_file(top)
    assert str(err.value).startswith(f"{top}:2:") and message in str(err.value)


def test_include_cycles_duplicates_and_depth_are_refused(tmp_path, monkeypatch):
    write(tmp_path / "a.pl", ":- dio_include('b.pl').\n")
    write(tmp_path / "b.pl", "% b\n:- dio_include('a.pl').\n")
    with pytest.raises(RulePackError, match=r"b\.pl:2: include cycle: a\.pl -> b\.pl -> a\.pl"):
        RulePack.from_file(tmp_path / "a.pl")
    write(tmp_path / "base.pl", BASE)
    top = write(tmp_path / "top.pl", ":- dio_include('base.pl').\n:- dio_include('base.pl').\n")
    with pytest.raises(RulePackError, match=r"top\.pl:2: base\.pl is already included"):
        RulePack.from_file(top)
    monkeypatch.setattr(rulepack, "MAX_INCLUDE_DEPTH", 3)
    for i in range(5):
        write(tmp_path / f"d{i}.pl", f":- dio_include('d{i + 1}.pl').\n")
    write(tmp_path / "d5.pl", BASE)
    with pytest.raises(RulePackError, match="includes nest deeper than 3 files"):
        RulePack.from_file(tmp_path / "d0.pl")


def test_include_must_be_a_directive_alone_on_its_line(tmp_path):
    write(tmp_path / "base.pl", BASE)
    for text, line in ((":- dio_include('base.pl'). b.\n", 1), ("b :- dio_include('base.pl').\n", 1),
                       ("b.\n:-\n  dio_include('base.pl').\n", 2)):
        with pytest.raises(RulePackError, match=r"alone on its line"):
            RulePack.from_file(write(tmp_path / "top.pl", text))
    with pytest.raises(RulePackError, match="needs the pack's directory"):
        RulePack.from_string(":- dio_include('base.pl').\n")
    pack = RulePack.from_string(":- dio_include('base.pl').\n", include_dir=tmp_path)
    assert pack.labels == {"crash": -1.0}
    # a commented-out include is a comment
    assert RulePack.from_string("% :- dio_include('base.pl').\n" + BASE).includes == ()


def test_shipped_progress_pack_works_from_a_copy_of_the_package_data(tmp_path):
    """An installed copy has rules/ as package data (dio_bench/rules/*.pl): the include
    resolves beside the pack wherever that directory is."""
    from dio_bench.scenarios import rule_pack

    for name in ("dynamic_obstacles.pl", "dynamic_obstacles_progress.pl"):
        (tmp_path / name).write_text(rule_pack(name).read_text())
    copy = RulePack.from_file(tmp_path / "dynamic_obstacles_progress.pl")
    here = RulePack.from_file(rule_pack("dynamic_obstacles_progress.pl"))
    assert copy.text == here.text and copy.sha256 == here.sha256
    assert list(copy.labels) == ["crash", "progress"]


@pytest.mark.parametrize("extra, match", [
    ("7**(7**10)::extra.", "probability of extra is not a number"),
    ("big :- " + ",".join(["true"] * 5000) + ".", "a clause of more than 16,384 characters"),
    ("big :- " + ",".join(["true"] * 300_000) + ".", "larger than a rule pack may be"),
])
def test_a_pack_that_would_run_unbounded_is_refused_at_once(extra, match):
    """Arithmetic in a probability and ProbLog's parse run in this process: a huge power and a
    huge clause are refused by their size, before either starts (the power once ran for
    minutes, the clause past 300 s)."""
    from dio_bench.scenarios import rule_pack

    text = rule_pack("dynamic_obstacles.pl").read_text() + "\n" + extra + "\n"
    with pytest.raises(RulePackError, match=match):
        RulePack.from_string(text)


def test_bounded_arithmetic_still_reads_the_usual_probabilities():
    from dio_bench.scenarios import rule_pack

    base = rule_pack("dynamic_obstacles.pl").read_text()
    for prob in ("1/5", "0.8/4", "0.5**2", "exp(-1)", "1-0.25", "-(-0.5)"):
        RulePack.from_string(base + f"\n{prob}::extra.\n")


def test_a_device_is_read_only_up_to_the_bound(tmp_path):
    with pytest.raises(RulePackError, match="larger than a rule pack may be"):
        RulePack.from_file("/dev/zero")


def test_a_quoted_code_loading_directive_is_refused_too():
    """`'use_module'` is `use_module` to Prolog: the static check once passed it as valid."""
    with pytest.raises(RulePackError, match="use_module/1 loads code"):
        RulePack.from_string(":- 'use_module'('evil.py').\ndio_label(crash, -1).\n"
                             "crash :- fail.\n")
