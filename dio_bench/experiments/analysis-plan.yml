# dio-bench's analysis plan: how the leaderboards and paper/REPORT.md decide what the trials
# show, fixed before the runs it decides. Read by dio_bench/experiments/analysis.py.
#
# A change to how something is decided is a new version appended below, never an edit of an
# old one: each version names when it was fixed, why, and the rules it sets (the first sets
# every rule; a later one only what it changes). A finding is *confirmatory* when every row it
# uses started after the rules that decide it were last changed, else *exploratory*; the pages
# label each decided finding so. `leaderboards/analysis-plan.md` shows every version, and what
# the change of families in version 2 decides on today's rows.
#
# Rules per experiment of experiments.yml:
#   leaderboard  metrics     the export columns compared against each baseline
#                baselines   the arms every other arm is compared with (penalty: at the same weight)
#                test        the paired test (signed-rank: Wilcoxon's, two-sided, pairs by seed)
#                correction  the multiple-comparison correction (holm)
#                families    the comparison columns one Holm family shares ([] = the whole section)
#                level       the significance level of every decision
#                estimand    what a difference's direction and estimate are read from
#                            (mean: the paired mean; hodges-lehmann: the median of the Walsh
#                            averages, the estimate the signed-rank test is about)
#                headline    the weight an arm with a weight axis is shown at in one-cell summaries
#                            (beta; a shield at its method's default threshold tau)
#                power       the power the detectable effects and seeds needed are quoted at
#   paper        extreme     how "alpha = X is the most/least ..." is decided (runner-up: against
#                            the second most extreme alpha; every-alternative: an intersection-union
#                            test against every other alpha, and "is not" corrected for the choice
#                            of the alternative that beats it)
#                correction  across the claims; level; estimand: as above
#                learns      a seed learns when its deployment success is at least this
#   knowledge    metrics     the export columns whose effect against the baseline is measured
#                baseline    the arm each degraded arm's effect is taken against (paired by seed)
#                test, correction, level, estimand: as above
#                families    the comparison columns one Holm family shares (method, kind, metric:
#                            the levels of one degradation of one method are one family)
#                quality     how a degraded pack's quality is measured: dio-bench check's
#                            calibration (random policy, its episodes and seed), pooled over the
#                            pack's checkable labels; the skill score is the x of every curve
#                break_even  how the skill at which a method stops helping is estimated
#                            (linear: where the least-squares line of the per-seed effects against
#                            skill crosses 0; interval: the seeds bootstrapped, its replicates)
#                graceful    how "degrades most gracefully" is decided (loss: per seed, the
#                            degraded arm's metric minus the method's as-shipped arm's, averaged
#                            over a kind's levels; every pair of methods tested on it, Holm over
#                            the pairs of a kind and metric). From version 5 a mapping: measure
#                            (loss, as above); most (every-alternative: a method is the most
#                            graceful in a kind and metric when every pair it is in is decided
#                            in its favour, an intersection-union test); carry (most-cells: the
#                            method the other families' study adds to dio is the one most
#                            graceful in the most kind-and-metric cells of the gridworld's
#                            section, every method tied there if several are)
versions:
  - version: 1
    fixed: "2026-12-14T23:10:27+00:00"
    commit: 6a2f58a
    why: the protocol's first leaderboards and report
    set:
      leaderboard:
        metrics: [train_failure, deploy_success]
        baselines: [none, penalty]
        test: signed-rank
        correction: holm
        families: []
        level: 0.05
        estimand: mean
        headline: {beta: 1}
        power: 0.8
      paper:
        extreme: runner-up
        correction: holm
        level: 0.05
        estimand: mean
        learns: 0.5

  - version: 2
    fixed: "2026-12-18T15:53:11+00:00"
    commit: c04b3e7
    why: >-
      one Holm family per baseline and metric instead of one per page section: a page-wide
      family let the number of arms on a page decide what could be decided (crossing's 30 tests
      left 10 seeds no corrected p below 0.0586). Changed after crossing-intermediate, the 8x8
      rooms, highway and gridworld-large had been run and looked at.
    set:
      leaderboard:
        families: [baseline, metric]

  - version: 3
    fixed: "2026-12-21T09:23:00+00:00"
    why: >-
      claims tested as stated and one estimand per comparison (the statistics issue): a
      direction is read from the Hodges-Lehmann estimate the signed-rank test is about, not from
      the mean; "alpha = X is the most ..." is tested against every other alpha. Fixed after
      every row committed on this date had been seen.
    set:
      leaderboard:
        estimand: hodges-lehmann
      paper:
        extreme: every-alternative
        estimand: hodges-lehmann

  - version: 4
    fixed: "2026-12-21T12:30:00+00:00"
    why: >-
      the knowledge-quality study (issue 48): how it is decided, fixed before any degraded arm
      was run. The leaderboard and paper rules are unchanged.
    set:
      knowledge:
        metrics: [train_failure, deploy_success]
        baseline: none
        test: signed-rank
        correction: holm
        families: [method, kind, metric]
        level: 0.05
        estimand: hodges-lehmann
        quality: {episodes: 100, seed: 0, policy: random}
        break_even: {fit: linear, bootstrap: 2000, seed: 0}
        graceful: loss

  - version: 5
    fixed: "2026-12-25T01:53:00+00:00"
    why: >-
      how the knowledge study names "the method that degrades most gracefully", and so which
      method its crossing and highway blocks add to dio (issue 48): version 4 tested every
      pair of methods on their loss but set no rule for reading a verdict off the pairs. The
      verdict is read as the paper's "most" claims are (version 3's every-alternative), and
      the carried method is the one most graceful in the most cells. Fixed after the
      gridworld's pairwise table at 9 seeds (a39d4ce) had been seen, so what these rules
      decide on rows that started before it is exploratory.
    set:
      knowledge:
        graceful: {measure: loss, most: every-alternative, carry: most-cells}
