"""Checking scenarios and rule packs: the scenario contract and the calibration of a pack.

Two questions, one package (a module each; both read a :mod:`~dio_bench.check.rollout`):

* :func:`contract` (:mod:`~dio_bench.check.contract`) — does a scenario keep the promises the
  harness relies on? Its environment passes gymnasium's ``check_env`` (PettingZoo's
  ``parallel_api_test`` for a multi-agent one), every episode of random rollouts ends in
  exactly one valid outcome, the adapter emits plain ground facts inside the pack's declared
  inputs and keys, the compiled engine agrees with the reference engine on the states it
  visits (and a second engine is served the circuits it compiled from the disk cache), and
  the smoke budget holds at least one learning update of every algorithm.
  ``dio-bench check --scenario S`` prints it; ``tests/test_contract.py`` runs it for every
  registered scenario (plugins included).

* :func:`calibration` (:mod:`~dio_bench.check.calibration`) — does a rule pack describe the
  scenario's world? Random rollouts (seeded) ask the oracle for P(L | s_t, a_t) *before* each
  step and record whether L was realised on that step (``scenario.realised[L](info)``). Per
  label: a reliability table (:func:`reliability`), the Brier score against the base rate's,
  and a verdict (:func:`verdict`). ``dio-bench check PACK --scenario S`` prints it and draws
  the reliability plot (:func:`plot`). It also profiles the pack's potential over the visited
  states (:func:`potential_profile`): Φ(s) = max_a Σ_L I(L)·P(L | s, a) is what the
  ``potential`` method shapes with, and where it sits at its ceiling in most states (a pack
  with a desirable label that some action nearly always earns), ``potential`` can use little
  of that label.

The verdict rule: a label is **MISCALIBRATED** when its Brier skill score against the base
rate is below 0 (the pack predicts worse than always answering the observed base rate), or
when some probability bin's observed frequency is beyond its binomial noise: a two-sided exact
binomial test of the bin's event count against its mean predicted probability, at level
:data:`ALPHA` divided by the number of bins (Bonferroni). Otherwise it is **calibrated**. (The
binomial with the bin's mean is wider than the exact Poisson-binomial of the bin's varying
probabilities, so the test errs towards "calibrated".)
"""

from dio_bench.check.calibration import (ALPHA, BINS, Bin, Calibration, Report, base_brier,
                                         brier, calibrate, calibration, describe_pack,
                                         format_report, plot, pooled, potential_profile,
                                         reliability, skill_line, verdict, vocabulary)
from dio_bench.check.contract import Result, contract, format_contract, smoke_updates
from dio_bench.check.rollout import Rollout, rollout, stepped_frequency

__all__ = ["ALPHA", "BINS", "Bin", "Calibration", "Report", "Result", "Rollout", "base_brier",
           "brier", "calibrate", "calibration", "contract", "describe_pack", "format_contract",
           "format_report", "plot", "potential_profile", "reliability", "rollout",
           "smoke_updates", "stepped_frequency", "verdict", "vocabulary"]
